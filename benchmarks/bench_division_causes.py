"""Why divisions are missed or false on the rounding + flicker movies: counts by cause.

Run: python benchmarks/bench_division_causes.py [n_seeds]  (default 10, 3-6 minutes)

The movies of ``bench_track_accuracy.py --rounding --flicker`` (300 x 360 px, 10 frames,
mitotic rounding (1.4, 2, 3), junction gain in [0.4, 1], 6 % of the junctions faded) are
segmented by ``segment_stack`` and tracked with persistence evidence. The confirmed
divisions are matched to the true ones (mother's centroid within 12 px, first frame of the
daughters within 1 frame; one to one, nearest first; the CTC measure of
``bench_track_accuracy.py`` differs a little). Each true cell is followed into the labels
(the cell holding most of it), and

* a **miss** is put in the first class that fits: *daughter unseen* (a daughter has no
  cell); *daughters one cell* in their first frame f, split by what the frames show (the
  single frame had them apart and the temporal layer merged them / apart in f + 1 / one
  cell in f + 1 too / f is the last frame); *daughter with a neighbour* in f (a daughter
  is < 0.7 of the cell holding her; apart in f + 1 / with a neighbour in f + 1 too / last
  frame); else *daughters fine* in f (then: a daughter with a neighbour in f + 1, the
  sisters one cell in f + 1, or neither);
* a **false call**: *first transition* (f = 1: frame 0 has no frame before it to mend it),
  *mother two true cells* (two true cells hold >= 0.2 of her each), *one true cell split*
  (both daughters mostly one true cell), else *other*; with the mother at the image edge
  or not.

Prints the tables and writes ``benchmarks/results/division_causes.csv``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import synthetic
from segtopo._atomic import write_csv
from segtopo.segment import segment_stack
from segtopo.track import track

ROUNDING = (1.4, 2.0, 3.0)
FLICKER = {"junction_gain": (0.4, 1.0), "junction_fade": 0.06}
RADIUS = 12.0
FINE = 0.7  # a daughter is this much of the cell holding her, or she shares it


def _holder(seg, truth, tid):
    """The cell of ``seg`` holding most of true cell ``tid``, and its share that is hers."""
    mask = truth == tid
    vals = seg[mask]
    vals = vals[vals > 0]
    if not vals.size:
        return None
    k = int(np.bincount(vals).argmax())
    return k, float((vals == k).sum() / (seg == k).sum())


def _match(truth_div, calls):
    """Pairs (true index, call index), nearest first, one to one."""
    pairs = []
    for i, t in truth_div.iterrows():
        for j, c in calls.iterrows():
            df = abs(int(c["frame"]) - int(t["frame"]))
            d = float(np.hypot(c["y"] - t["y"], c["x"] - t["x"]))
            if df <= 1 and d <= RADIUS:
                pairs.append((d + 100 * df, i, j))
    used_t, used_c = set(), set()
    for _, i, j in sorted(pairs):
        if i not in used_t and j not in used_c:
            used_t.add(i)
            used_c.add(j)
    return used_t, used_c


def _miss_cause(f, a, b, seg, single, truth, last):
    at = [_holder(seg[f], truth[f], d) for d in (a, b)]
    if None in at:
        return "daughter unseen"
    nxt = [_holder(seg[f + 1], truth[f + 1], d) for d in (a, b)] if f < last else [None, None]
    if at[0][0] == at[1][0]:
        alone = [_holder(single[f], truth[f], d) for d in (a, b)]
        if None not in alone and alone[0][0] != alone[1][0] and min(x[1] for x in alone) >= FINE:
            return "daughters one cell: the layer merged them"
        if f == last or None in nxt:
            return "daughters one cell: last frame"
        return "daughters one cell: " + ("apart in f+1" if nxt[0][0] != nxt[1][0]
                                         else "one cell in f+1 too")
    if min(x[1] for x in at) < FINE:
        if f == last or None in nxt:
            return "daughter with a neighbour: last frame"
        return "daughter with a neighbour: " + (
            "also in f+1" if min(x[1] for x in nxt) < FINE else "apart in f+1")
    if f < last and None not in nxt:
        if nxt[0][0] == nxt[1][0]:
            return "daughters fine: one cell in f+1"
        if min(x[1] for x in nxt) < FINE:
            return "daughters fine: a daughter with a neighbour in f+1"
    return "daughters fine: other"


def _false_cause(c, seg, truth):
    f = int(c["frame"])
    if f == 1:
        return "first transition"
    mother = seg[f - 1] == c["parent_track_id"]
    under = truth[f - 1][mother]
    under = under[under > 0]
    if under.size and (np.bincount(under) >= 0.2 * mother.sum()).sum() >= 2:
        return "mother two true cells"
    owners = []
    for d in (c["daughter_a"], c["daughter_b"]):
        v = truth[f][seg[f] == d]
        v = v[v > 0]
        owners.append(int(np.bincount(v).argmax()) if v.size else -1)
    if owners[0] == owners[1] >= 0:
        return "one true cell split"
    return "other"


def main(n_seeds=10):
    rows = []
    for seed in range(n_seeds):
        m = synthetic.proliferating_timelapse((300, 360), n_frames=10, seed=seed, sigma_A=0.002,
                                              sigma_lambda=0.5, mitotic_rounding=ROUNDING,
                                              **FLICKER)
        truth = np.stack(list(m.track_id_frames()))
        single = list(segment_stack(m.images, temporal=False))
        seg = []
        res = track(segment_stack(m.images), on_frame=lambda t, f, seg=seg: seg.append(np.array(f)),
                    division_evidence="persistence")
        last = len(seg) - 1
        where = res.tracks.set_index(["track_id", "frame"])[["y", "x"]]
        calls = res.divisions[res.divisions["confirmed"]].copy()
        key = pd.MultiIndex.from_arrays([calls["parent_track_id"], calls["frame"] - 1])
        calls[["y", "x"]] = where.reindex(key).to_numpy()  # the mother in her last frame
        tdiv = m.divisions.reset_index(drop=True)
        calls = calls.reset_index(drop=True)
        hit_t, hit_c = _match(tdiv, calls)
        border = m.tracks.set_index(["track_id", "frame"])["is_border"]
        for i, t in tdiv.iterrows():
            if i in hit_t:
                continue
            f = int(t["frame"])
            rows.append({"seed": seed, "kind": "miss", "frame": f,
                         "border": bool(border.loc[(t["parent_track_id"], f - 1)]),
                         "cause": _miss_cause(f, t["daughter_a"], t["daughter_b"], seg,
                                              single, truth,
                                              last)})
        for j, c in calls.iterrows():
            if j in hit_c:
                continue
            rows.append({"seed": seed, "kind": "false", "frame": int(c["frame"]),
                         "border": bool(c["mother_is_border"]),
                         "cause": _false_cause(c, seg, truth)})
        print(f"seed {seed}: {len(tdiv)} true, {len(calls)} confirmed, {len(hit_t)} matched",
              flush=True)
    table = pd.DataFrame(rows)
    for kind, g in table.groupby("kind", sort=False):
        counts = g.groupby(["cause", "border"]).size().unstack(fill_value=0)
        counts = counts.rename(columns={False: "interior", True: "edge"})
        print(f"\n{kind} ({len(g)}):\n{counts.to_string()}")
    out = Path(__file__).resolve().parent / "results" / "division_causes.csv"
    write_csv(out, table)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 10)
