"""T1 transitions: precision and recall against the synthetic truth, from true labels and
from raw images segmented with and without junction flicker and mitotic rounding.

Run: python benchmarks/bench_t1.py [--default-only] [--seeds N] [--first-seed S] [--cache FILE]
     python benchmarks/bench_t1.py --speed TABLES [--against CHECKOUT]

For 6 seeds, a synthetic proliferating movie (``synthetic.proliferating_timelapse``, 300 x 360
px, 12 frames) is tracked (``segtopo.track.track``) from five label stacks: its true labels;
``segment_stack`` of its rendered frames; ``segment_stack`` of frames rendered with junction
flicker (``junction_gain=(0.4, 1)``, ``junction_fade=0.06``); the true labels of the same seed
with mitotic rounding (``mitotic_rounding=(1.4, 2, 3)``), and ``segment_stack`` of that movie
rendered with flicker. Its T1 events (``find_t1`` at several settings, and the naive baseline:
every change of contact between two consecutive frames) are compared with the truth. Our
cells are mapped to the true ones frame by frame (the true cell covering more than half of
ours). ``--default-only`` scores ``find_t1``'s defaults only (run it with another checkout
on PYTHONPATH to score that code the same way).

The truth (``true_changes``): a pair's state, touching or not in the exact Voronoi geometry,
counts when it holds 2 frames, a mother is represented by her daughters for 2 frames after her
last one, and a change runs between two states that hold. So a four-fold vertex that jitters
for a frame (an edge of 0.5 px that appears and goes) and a mother whose edge goes in her last
frame while her daughter touches the cell in the next are no changes; ``movie.t1`` lists them.
A label image can show a change only when the edge is long enough to survive its 1-px
membrane (about 2 px, VISIBLE): a call matches a true change when it has the same pair and
kind and lies within one frame of the frames the label image can show it at (the change's
frames, plus the frames of the edge under VISIBLE px just before a loss or after a gain).

* recall: of the true changes whose two cells' own edge is >= 3 px in one of the 3 frames on
  its side (before a loss, after a gain), between cells wholly in view from the frame before
  the change to its last frame.
* precision (edges >= 3 px): of our calls between cells wholly in view in t-2 .. t whose true
  edge is >= 3 px in one of the 3 frames on its side, those at a true change.
* all calls: precision of every call between cells in view (at a true change of any edge
  length), and ``strict``: right only at a true change of an edge >= 3 px (a call at a true
  change of shorter edges counts false).
* ``old_*``: the measures of the previous version of this benchmark (the truth is
  ``movie.t1`` as listed, matched within one frame of its frame), for comparison.

Writes ``benchmarks/results/t1.csv`` (or ``t1_default.csv``; other seeds than 0-5:
``t1_seeds6-11.csv`` and so on).

``--speed TABLES``: the time of ``find_t1`` (defaults) on the tracks and pairs pickled in
TABLES (made by a tracked synthetic movie of 600 x 720 px and 30 frames when absent), best of
5, in a subprocess of this checkout and one with CHECKOUT (default ``/work/main``) first on
PYTHONPATH, alternated 3 times; prints both and the ratio.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import synthetic
from segtopo._atomic import write_csv
from segtopo.segment import segment_stack
from segtopo.track import find_t1, track

MIN_EDGE = 3.0
FLICKER = {"junction_gain": (0.4, 1.0), "junction_fade": 0.06}
ROUNDING = {"mitotic_rounding": (1.4, 2, 3)}
CONDITIONS = ("true labels", "segmented", "segmented, flicker", "true labels, rounding",
              "segmented, rounding + flicker")
_LADDER = [("every contact change (naive)", None), *(
    (f"persistence {k}, blink {b}", {"persistence": k, "blink": b})
    for k, b in ((1, 0), (2, 0), (3, 0), (1, 3), (2, 2), (2, 3), (2, 4), (3, 3))), *(
    (f"persistence {k}, blink {b}, vertex", {"persistence": k, "blink": b, "vertex": True})
    for k, b in ((2, 0), (2, 2), (2, 3), (2, 4), (3, 2), (3, 3))), *(
    (f"persistence 2, blink 2, vertex, min_edge {m}",
     {"persistence": 2, "blink": 2, "vertex": True, "min_edge": m}) for m in (2, 3)), *(
    (f"persistence 2, blink 3, vertex, area_jump {j}",
     {"persistence": 2, "blink": 3, "vertex": True, "area_jump": j}) for j in (1.5, 1.6, 1.8))]
# every setting names its area_jump (None = off), so the ladder reads the same whatever
# find_t1's default is
SETTINGS = [(name, kw if kw is None else {"area_jump": None, **kw}) for name, kw in _LADDER]


def vertex_table(labels, tracks: pd.DataFrame) -> pd.DataFrame:
    """``topology.vertex_pairs`` of every frame of ``labels``, in the track ids of ``tracks``."""
    from segtopo.topology import vertex_pairs

    rows = []
    for t, lab in enumerate(labels):
        v = vertex_pairs(lab)
        cells = tracks[tracks["frame"] == t].set_index("label")["track_id"]
        a = cells.reindex(v["label_a"]).to_numpy()
        b = cells.reindex(v["label_b"]).to_numpy()
        ok = ~(np.isnan(a) | np.isnan(b)) if a.dtype.kind == "f" else np.ones(a.size, bool)
        a, b = a[ok].astype(np.int64), b[ok].astype(np.int64)
        rows.append(pd.DataFrame({"frame": t, "track_a": np.minimum(a, b),
                                  "track_b": np.maximum(a, b)}))
    return pd.concat(rows, ignore_index=True)


def _lengths(nb: pd.Series, frames, a, b) -> np.ndarray:
    """True edge length of pairs (a, b) in ``frames``; NaN where they do not touch."""
    return nb.reindex(pd.MultiIndex.from_arrays([frames, a, b])).to_numpy()


def _existing_long(events: pd.DataFrame, nb: pd.Series, window: int = 3) -> np.ndarray:
    """Is the true edge >= MIN_EDGE px in one of ``window`` frames on its side of the change?

    The side where the edge exists: before a loss (frames t-window .. t-1), after a gain
    (t .. t+window-1). An edge shrinks gradually to a T1, so the frame next to the change
    always shows it short.
    """
    best = np.zeros(len(events))
    lost = (events["kind"] == "lost").to_numpy()
    for d in range(window):
        fr = np.where(lost, events["frame"] - 1 - d, events["frame"] + d)
        best = np.fmax(best, np.nan_to_num(_lengths(nb, fr, events["track_a"],
                                                    events["track_b"])))
    return best >= MIN_EDGE


def _absent_other_side(events: pd.DataFrame, nb: pd.Series) -> np.ndarray:
    """The true tissue has no edge of the pair on the other side of the change."""
    lost = (events["kind"] == "lost").to_numpy()
    other = np.where(lost, events["frame"], events["frame"] - 1)
    return np.isnan(_lengths(nb, other, events["track_a"], events["track_b"]))


def _in_view(events: pd.DataFrame, movie, back=(0, 1)) -> np.ndarray:
    """Both cells wholly in view in frames t - d for d in ``back``.

    The true edge lengths are those of the whole Voronoi tissue; at the image edge a long
    edge may lie outside the view, where no label image shows it.
    """
    inner = movie.tracks.loc[~movie.tracks["is_border"].astype(bool), ["frame", "track_id"]]
    keys = set(zip(inner["frame"], inner["track_id"], strict=True))
    return np.array([all((f - d, c) in keys for d in back for c in (a, b))
                     for f, a, b in zip(events["frame"], events["track_a"], events["track_b"],
                                        strict=True)], bool)


def _resolvable(movie, nb, window: int = 3) -> pd.DataFrame:
    """True T1 events of long edges whose new state holds for ``window - 1`` more frames."""
    t1 = movie.t1
    ok = _existing_long(t1, nb, window) & _absent_other_side(t1, nb)
    last = int(movie.tracks["frame"].max())
    back = {(f, a, b) for f, a, b in zip(t1["frame"], t1["track_a"], t1["track_b"], strict=True)}
    holds = np.array([not any((f + d, a, b) in back for d in range(1, window))
                      and f + window - 1 <= last
                      for f, a, b in zip(t1["frame"], t1["track_a"], t1["track_b"], strict=True)])
    return t1[ok & holds & _in_view(t1, movie)]


VISIBLE = 2.0  # px: a shorter true edge may be hidden by the 1-px membrane of a label image
HOLD = 2  # frames a true state must hold to be a state rather than a jitter of the vertex


def true_changes(movie) -> pd.DataFrame:
    """The neighbour changes of the synthetic tissue, as a state that holds, by lineage.

    ``movie.t1`` lists every change of the Voronoi neighbour set between consecutive frames,
    including the jitter of a four-fold vertex (an edge of 0.5 px for one frame) and a
    mother that loses a neighbour in her last frame while her daughter touches it in the
    next. Here, as for the persistence rule itself, a pair's state (touching or not) counts
    when it holds ``HOLD`` frames, a mother is represented by her daughters for ``HOLD``
    frames after her last one, and a change runs over the frames between two states that
    hold (``first`` .. ``last``, usually one frame). Columns: ``first``, ``last``, ``track_a``,
    ``track_b``, ``kind``, ``long`` (the two cells' own edge is >= MIN_EDGE px in one of the
    3 frames on its side), ``see_first`` .. ``see_last`` (the frames a label image can show
    the change at: the edge's frames under VISIBLE px before a loss or after a gain added).
    """
    tr = movie.tracks[["frame", "track_id", "parent_track_id"]].astype(np.int64)
    first = tr.groupby("track_id")["frame"].min()
    last = tr.groupby("track_id")["frame"].max()
    par = tr.drop_duplicates("track_id").set_index("track_id")["parent_track_id"]
    dau = par[(par > 0) & par.isin(last.index)]
    dau = dau[first.loc[dau.index].to_numpy() == last.loc[dau.to_numpy()].to_numpy() + 1]
    mother = dau.to_dict()

    def rep(c, f):
        m = mother.get(c)
        return m if m is not None and f <= last[m] + HOLD else c

    native = set(zip(tr["frame"], tr["track_id"], strict=True))
    present = native | {(f, mother[c]) for f, c in native if rep(c, f) != c}
    length = {}
    for f, a, b, ln in movie.neighbors[["frame", "track_a", "track_b", "length"]].itertuples(
            index=False):
        for x, y in {(a, b), (rep(a, f), b), (a, rep(b, f)), (rep(a, f), rep(b, f))}:
            if x != y:
                key = (f, min(x, y), max(x, y))
                length[key] = max(length.get(key, 0.0), ln)
    frames = sorted({f for f, _ in present})
    rows = []
    for a, b in sorted({(x, y) for _, x, y in length}):
        fr = [f for f in frames if (f, a) in present and (f, b) in present]
        ln = np.array([length.get((f, a, b), 0.0) for f in fr])
        own = np.array([(f, a) in native and (f, b) in native for f in fr])
        on = ln > 0
        runs = np.flatnonzero(np.r_[True, on[1:] != on[:-1]])
        ends = np.r_[runs[1:], on.size]
        held = [(s, e) for i, (s, e) in enumerate(zip(runs, ends, strict=True))
                if i == 0 or e - s >= HOLD]
        for (_, e0), (s1, e1) in zip(held, held[1:], strict=False):
            if on[e0 - 1] == on[s1]:
                continue  # the vertex jittered and came back
            f0, f1 = fr[e0], fr[s1]  # the change runs over frames f0 .. f1
            if not all((f, c) in native for f in (f0 - 1, f1) for c in (a, b)):
                continue  # dated where a mother is already gone: the division's business
            gained = bool(on[s1])
            # the two cells' own edge (not a daughter's) decides "long"
            side = np.where(own, ln, 0)
            side = side[s1:min(s1 + 3, e1)] if gained else side[max(e0 - 3, 0):e0]
            lo, hi = e0, s1
            if gained:
                while hi + 1 < e1 and ln[hi] < VISIBLE:
                    hi += 1
            else:
                while lo > 0 and 0 < ln[lo - 1] < VISIBLE:
                    lo -= 1
            rows.append((f0, f1, a, b, "gained" if gained else "lost",
                         bool(side.max(initial=0) >= MIN_EDGE), fr[lo], fr[hi]))
    return pd.DataFrame(rows, columns=["first", "last", "track_a", "track_b", "kind", "long",
                                       "see_first", "see_last"])


def _in_view_span(changes: pd.DataFrame, movie) -> np.ndarray:
    """Both cells wholly in view from the frame before a change to its last frame."""
    inner = movie.tracks.loc[~movie.tracks["is_border"].astype(bool), ["frame", "track_id"]]
    keys = set(zip(inner["frame"], inner["track_id"], strict=True))
    return np.array([all((f, c) in keys for f in range(f0 - 1, f1 + 1) for c in (a, b))
                     for f0, f1, a, b in zip(changes["first"], changes["last"],
                                             changes["track_a"], changes["track_b"],
                                             strict=True)], bool)


def _window_keys(changes: pd.DataFrame, tol: int = 1) -> set:
    """(frame, a, b, kind) of every frame a call may carry to match one of ``changes``."""
    return {(f, a, b, k) for f0, f1, a, b, k in zip(
        changes["see_first"], changes["see_last"], changes["track_a"], changes["track_b"],
        changes["kind"], strict=True) for f in range(f0 - tol, f1 + tol + 1)}


def _hit(ev: pd.DataFrame, keys: set) -> np.ndarray:
    return np.array([(f, a, b, k) in keys for f, a, b, k in zip(
        ev["frame"], ev["track_a"], ev["track_b"], ev["kind"], strict=True)], bool)


def _found(truth: pd.DataFrame, ev: pd.DataFrame, tol: int = 1) -> np.ndarray:
    """For each true change: a call of the same pair and kind in its window."""
    keys = set(zip(ev["frame"], ev["track_a"], ev["track_b"], ev["kind"], strict=True))
    return np.array([any((f, a, b, k) in keys for f in range(f0 - tol, f1 + tol + 1))
                     for f0, f1, a, b, k in zip(truth["see_first"], truth["see_last"],
                                                truth["track_a"], truth["track_b"],
                                                truth["kind"], strict=True)], bool)


def _cell_map(labels, movie, res) -> pd.Series:
    """(frame, our track id) -> true track id: the true cell covering > 1/2 of ours."""
    parts = []
    for t, (ours, true) in enumerate(zip(labels, movie.labels, strict=True)):
        a, b = ours.astype(np.int64).ravel(), true.astype(np.int64).ravel()
        both = (a > 0) & (b > 0)
        u, n = np.unique(a[both] << 32 | b[both], return_counts=True)
        la, lb = u >> 32, u & 0xFFFFFFFF
        area = np.bincount(a, minlength=int(la.max(initial=0)) + 1)
        keep = n > area[la] / 2
        parts.append(pd.DataFrame({"frame": t, "label": la[keep], "true_label": lb[keep]}))
    m = pd.concat(parts, ignore_index=True)
    m = m.merge(movie.tracks[["frame", "label", "track_id"]].rename(
        columns={"label": "true_label", "track_id": "true_id"}), on=["frame", "true_label"])
    m = res.tracks[["frame", "label", "track_id"]].merge(m, on=["frame", "label"])
    return m.set_index(["frame", "track_id"])["true_id"]


def _to_truth(events: pd.DataFrame, cells: pd.Series) -> pd.DataFrame:
    a = cells.reindex(pd.MultiIndex.from_arrays([events["frame"], events["track_a"]]))
    b = cells.reindex(pd.MultiIndex.from_arrays([events["frame"], events["track_b"]]))
    a, b = a.to_numpy(), b.to_numpy()
    out = pd.DataFrame({"frame": events["frame"].to_numpy(), "track_a": np.fmin(a, b),
                        "track_b": np.fmax(a, b), "kind": events["kind"].to_numpy()})
    out = out[~(np.isnan(a) | np.isnan(b) | (a == b))]
    return out.astype({"track_a": np.int64, "track_b": np.int64})


def _match(ev: pd.DataFrame, ref: pd.DataFrame, tol: int = 1) -> np.ndarray:
    """For each row of ev: is the same (pair, kind) in ref within ``tol`` frames?"""
    keys = set(zip(ref["frame"], ref["track_a"], ref["track_b"], ref["kind"], strict=True))
    return np.array([any((f + d, a, b, k) in keys for d in range(-tol, tol + 1))
                     for f, a, b, k in zip(ev["frame"], ev["track_a"], ev["track_b"], ev["kind"],
                                           strict=True)], bool)


def naive_t1(tracks: pd.DataFrame, pairs: pd.DataFrame) -> pd.DataFrame:
    """The baseline: every change of contact between two consecutive frames, between cells
    present in both (so no division is an exchange)."""
    cells = {t: set(g) for t, g in tracks.groupby("frame")["track_id"]}
    by = {t: set(zip(g["track_a"], g["track_b"], strict=True)) for t, g in pairs.groupby("frame")}
    rows = []
    for t in sorted(cells)[1:]:
        both = cells[t] & cells.get(t - 1, set())
        old = {p for p in by.get(t - 1, ()) if p[0] in both and p[1] in both}
        new = {p for p in by.get(t, ()) if p[0] in both and p[1] in both}
        rows += [(t, a, b, "lost") for a, b in sorted(old - new)]
        rows += [(t, a, b, "gained") for a, b in sorted(new - old)]
    return pd.DataFrame(rows, columns=["frame", "track_a", "track_b", "kind"])


def _movies(seed):
    """The label stacks of one synthetic tissue (with and without rounding), and the tissue."""
    kw = {"n_frames": 12, "seed": seed}
    clean = synthetic.proliferating_timelapse((300, 360), **kw)
    yield CONDITIONS[0], clean.labels, clean
    yield CONDITIONS[1], np.stack(list(segment_stack(clean.images))), clean
    flicker = synthetic.proliferating_timelapse((300, 360), **kw, **FLICKER)
    yield CONDITIONS[2], np.stack(list(segment_stack(flicker.images))), clean
    rounding = synthetic.proliferating_timelapse((300, 360), **kw, **ROUNDING, **FLICKER)
    yield CONDITIONS[3], rounding.labels, rounding
    yield CONDITIONS[4], np.stack(list(segment_stack(rounding.images))), rounding


def contexts(seeds, cache=None):
    """Per seed and condition: the tracking and the truth it is scored against.

    ``cache``: a pickle holding them (written when absent), so settings can be compared
    without segmenting and tracking again.
    """
    if cache is not None and Path(cache).is_file():
        yield from pd.read_pickle(cache)
        return
    out = []
    t0 = time.perf_counter()
    for seed in seeds:
        for cond, labels, movie in _movies(seed):
            res = track(labels)
            nb = movie.neighbors.set_index(["frame", "track_a", "track_b"])["length"]
            nb = nb[~nb.index.duplicated()]
            changes = true_changes(movie)
            ctx = {"condition": cond, "seed": seed, "tracks": res.tracks, "pairs": res.pairs,
                   "vertices": vertex_table(labels, res.tracks),
                   "cells": _cell_map(labels, movie, res), "nb": nb,
                   "resolvable": _resolvable(movie, nb), "changes": changes,
                   "truth": changes[changes["long"] & _in_view_span(changes, movie)],
                   "movie_tracks": movie.tracks[["frame", "track_id", "is_border"]],
                   "movie_t1": movie.t1}
            if cache is None:
                yield ctx
            else:
                out.append(ctx)
        print(f"seed {seed} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    if cache is not None:
        pd.to_pickle(out, cache)
        yield from out


class _View:
    """The parts of a movie that scoring reads (``_in_view``)."""

    def __init__(self, tracks, t1):
        self.tracks, self.t1 = tracks, t1


def score(ctx: dict, ev: pd.DataFrame) -> dict:
    """The counts of one setting's calls ``ev`` (in our track ids) on one movie ``ctx``."""
    movie, nb, changes, truth = (_View(ctx["movie_tracks"], ctx["movie_t1"]), ctx["nb"],
                                 ctx["changes"], ctx["truth"])
    any_keys, long_keys = _window_keys(changes), _window_keys(changes[changes["long"]])
    ev = _to_truth(ev, ctx["cells"])
    calls = ev[_in_view(ev, movie, back=(0, 1, 2))]
    strict = calls[_existing_long(calls, nb)]
    lenient = strict[_absent_other_side(strict, nb)]
    resolvable = ctx["resolvable"]
    return {"calls": len(calls), "at_change": int(_hit(calls, any_keys).sum()),
            "calls_long": len(strict),
            "long_at_change": int(_hit(strict, any_keys).sum()),
            "at_long_change": int(_hit(calls, long_keys).sum()),
            "truth": len(truth), "truth_found": int(_found(truth, ev).sum()),
            "events": len(strict), "right": int(_match(strict, movie.t1).sum()),
            "events_lenient": len(lenient),
            "right_lenient": int(_match(lenient, movie.t1).sum()),
            "true": len(resolvable),
            "found": int(_match(resolvable, ev).sum()),
            "found_within_2": int(_match(resolvable, ev, tol=2).sum())}


def run_setting(ctx: dict, kw) -> pd.DataFrame:
    """``find_t1`` at setting ``kw`` (None: the naive baseline) on one movie's tracking."""
    if kw is None:
        return naive_t1(ctx["tracks"], ctx["pairs"])
    if kw.get("vertex"):
        kw = {**{k: v for k, v in kw.items() if k != "vertex"}, "vertices": ctx["vertices"]}
    return find_t1(ctx["tracks"], ctx["pairs"], **kw)


def main(seeds=range(6), default_only=False, cache=None):
    import inspect

    # find_t1's defaults, with the vertex pairs where this checkout's find_t1 takes them
    vertex = "vertices" in inspect.signature(find_t1).parameters
    settings = [("defaults", {"vertex": True} if vertex else {})] if default_only else SETTINGS
    rows = []
    t0 = time.perf_counter()
    for ctx in contexts(seeds, cache):
        for name, kw in settings:
            rows.append({"condition": ctx["condition"], "setting": name, "seed": ctx["seed"],
                         **score(ctx, run_setting(ctx, kw))})
    t = pd.DataFrame(rows)
    g = t.groupby(["condition", "setting"], sort=False).sum(numeric_only=True).drop(columns="seed")
    g["precision"] = g["long_at_change"] / g["calls_long"]
    g["precision_all"] = g["at_change"] / g["calls"]
    g["precision_all_strict"] = g["at_long_change"] / g["calls"]
    g["recall"] = g["truth_found"] / g["truth"]
    g["old_precision"] = g["right"] / g["events"]
    g["old_precision_lenient"] = g["right_lenient"] / g["events_lenient"]
    g["old_recall"] = g["found"] / g["true"]
    g["old_recall_within_2"] = g["found_within_2"] / g["true"]
    pd.set_option("display.width", 250)
    print(g[["calls_long", "precision", "calls", "precision_all", "precision_all_strict",
             "truth", "recall", "events",
             "old_precision", "old_precision_lenient", "true", "old_recall",
             "old_recall_within_2"]].round(3).to_string())
    seeds = list(seeds)
    tag = "" if seeds == list(range(6)) else f"_seeds{seeds[0]}-{seeds[-1]}"
    out = Path(__file__).resolve().parent / "results" / (
        f"t1_default{tag}.csv" if default_only else f"t1{tag}.csv")
    write_csv(out, g.reset_index())
    print(f"({time.perf_counter() - t0:.0f} s) wrote {out}")


_TIME = """
import sys, time, pandas as pd
from segtopo.track import find_t1
import inspect
tables = pd.read_pickle(sys.argv[1])
tracks, pairs = tables[:2]
kw = ({"vertices": tables[2]} if len(tables) > 2
      and "vertices" in inspect.signature(find_t1).parameters else {})
best = float("inf")
for _ in range(5):
    t0 = time.perf_counter()
    n = len(find_t1(tracks, pairs, **kw))
    best = min(best, time.perf_counter() - t0)
print(best, n)
"""


def speed(tables: str, against: str) -> None:
    import os
    import subprocess
    import sys

    if not Path(tables).is_file():
        movie = synthetic.proliferating_timelapse((600, 720), n_frames=30, seed=0, render=False)
        res = track(movie.labels)
        pd.to_pickle((res.tracks, res.pairs, res.vertices), tables)
    tracks, pairs = pd.read_pickle(tables)[:2]
    here = str(Path(__file__).resolve().parent.parent)
    times = {"this checkout": [], against: []}
    for _ in range(3):
        for name, path in (("this checkout", here), (against, against)):
            env = {**os.environ, "PYTHONPATH": path}
            out = subprocess.run([sys.executable, "-c", _TIME, tables], env=env, check=True,
                                 capture_output=True, text=True, cwd="/").stdout.split()
            times[name].append((float(out[0]), int(out[1])))
    (a, na), (b, nb) = min(times["this checkout"]), min(times[against])
    print(f"find_t1 on {len(tracks)} track rows, {len(pairs)} pair rows: this checkout "
          f"{a * 1e3:.1f} ms ({na} events), {against} {b * 1e3:.1f} ms ({nb} events): "
          f"ratio {a / b:.2f}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--default-only", action="store_true",
                    help="score find_t1's defaults only (e.g. another checkout's)")
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--first-seed", type=int, default=0,
                    help="seeds FIRST .. FIRST + SEEDS - 1 (6: the seeds held out while the "
                         "rules were designed on 0-5)")
    ap.add_argument("--cache", metavar="FILE",
                    help="keep the trackings in FILE (a pickle) and read them from it")
    ap.add_argument("--speed", metavar="TABLES", help="time find_t1 against another checkout")
    ap.add_argument("--against", default="/work/main", help="the other checkout (--speed)")
    args = ap.parse_args()
    if args.speed:
        speed(args.speed, args.against)
    else:
        main(range(args.first_seed, args.first_seed + args.seeds), args.default_only,
             args.cache)
