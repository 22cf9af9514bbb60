"""T1 transitions: precision and recall against the synthetic truth, from true labels and
from raw images segmented with and without junction flicker.

Run: python benchmarks/bench_t1.py

For 6 seeds, a synthetic proliferating movie (``synthetic.proliferating_timelapse``, 300 x 360
px, 12 frames) is tracked (``segtopo.track.track``) from three label stacks of the same tissue:
its true labels; ``segment_stack`` of its rendered frames; ``segment_stack`` of frames rendered
with junction flicker (``junction_gain=(0.4, 1)``, ``junction_fade=0.06``). Its T1 events
(``find_t1``, at several settings, and the naive baseline: every change of contact between
two consecutive frames) are compared with the true neighbour changes of the Voronoi geometry
(``movie.t1``). Our cells are mapped to the true ones frame by frame (the true cell covering
more than half of ours).

Recall: a true change counts when its edge is at least 3 px long in one of the 3 frames on
the side where it exists (before a loss, after a gain: an edge shrinks gradually, so the frame
next to the change always shows it short) and absent from the true tissue on the other side,
the new state holds for 2 more frames (a four-fold vertex that jitters back is no exchange),
and both cells are wholly in view in the frames before and at the change. It is found when we
list the same pair and kind within one frame.

Precision, two ways (an event is right when the truth lists the same pair and kind within one
frame):

* ``strict``: our events between cells wholly in view in the true frames t-2 .. t whose
  true edge is >= 3 px in one of the 3 frames on the side where it exists. A junction that
  fades for a frame, or a short edge that blinks in the label image, counts as false.
* ``lenient`` (the measure used before): only our events whose true edge is, in addition,
  absent on the other side, i.e. where the truth did change (the timing is what is scored).

Writes ``benchmarks/results/t1.csv``.
"""

from __future__ import annotations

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
CONDITIONS = ("true labels", "segmented", "segmented, flicker")
SETTINGS = [("every contact change (naive)", None), *(
    (f"persistence {k}" + (f", min_edge {e}" if e > 1 else ""), {"persistence": k, "min_edge": e})
    for k, e in ((1, 1), (2, 1), (3, 1), (2, 2), (2, 3)))]
DEFAULT = "persistence 2"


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
    """The three label stacks of one synthetic tissue, and the tissue."""
    clean = synthetic.proliferating_timelapse((300, 360), n_frames=12, seed=seed)
    flicker = synthetic.proliferating_timelapse((300, 360), n_frames=12, seed=seed, **FLICKER)
    yield CONDITIONS[0], clean.labels, clean
    yield CONDITIONS[1], np.stack(list(segment_stack(clean.images))), clean
    yield CONDITIONS[2], np.stack(list(segment_stack(flicker.images))), clean


def main(seeds=range(6)):
    rows = []
    t0 = time.perf_counter()
    for seed in seeds:
        for cond, labels, movie in _movies(seed):
            res = track(labels)
            cells = _cell_map(labels, movie, res)
            nb = movie.neighbors.set_index(["frame", "track_a", "track_b"])["length"]
            nb = nb[~nb.index.duplicated()]
            resolvable = _resolvable(movie, nb)
            for name, kw in SETTINGS:
                ev = (naive_t1(res.tracks, res.pairs) if kw is None
                      else find_t1(res.tracks, res.pairs, **kw))
                ev = _to_truth(ev, cells)
                strict = ev[_in_view(ev, movie, back=(0, 1, 2)) & _existing_long(ev, nb)]
                lenient = strict[_absent_other_side(strict, nb)]
                rows.append({"condition": cond, "setting": name, "seed": seed,
                             "events": len(strict), "right": int(_match(strict, movie.t1).sum()),
                             "events_lenient": len(lenient),
                             "right_lenient": int(_match(lenient, movie.t1).sum()),
                             "true": len(resolvable),
                             "found": int(_match(resolvable, ev).sum()),
                             "found_within_2": int(_match(resolvable, ev, tol=2).sum())})
        print(f"seed {seed} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    t = pd.DataFrame(rows)
    g = t.groupby(["condition", "setting"], sort=False).sum(numeric_only=True).drop(columns="seed")
    g["precision"] = g["right"] / g["events"]
    g["precision_lenient"] = g["right_lenient"] / g["events_lenient"]
    g["recall"] = g["found"] / g["true"]
    g["recall_within_2"] = g["found_within_2"] / g["true"]
    pd.set_option("display.width", 200)
    print(g[["events", "precision", "precision_lenient", "true", "recall",
             "recall_within_2"]].round(3).to_string())
    out = Path(__file__).resolve().parent / "results" / "t1.csv"
    write_csv(out, g.reset_index())
    print(f"({time.perf_counter() - t0:.0f} s) wrote {out}")


if __name__ == "__main__":
    main()
