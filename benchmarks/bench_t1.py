"""T1 transitions from true labels: precision and recall against the synthetic truth.

Run: python benchmarks/bench_t1.py

For 6 seeds, a synthetic proliferating movie (``synthetic.proliferating_timelapse``, 300 x 360
px, 12 frames) is tracked from its true labels (``segtopo.track.track``) and its T1 events
(``find_t1``) are compared with the true neighbour changes of the Voronoi geometry
(``movie.t1``), at persistence 1 to 4. Our track ids are mapped to the true ones through
the label of each cell in each frame. A true change counts for recall when its edge is at
least 3 px long in one of the 3 frames on the side where it exists (before a loss, after a
gain: an edge shrinks gradually, so the frame next to the change always shows it short) and
absent from the true tissue on the other side, and the new state
holds for 2 more frames (a four-fold vertex that jitters back is no exchange), and both
cells are wholly in view in the frames before and at the change (the true lengths are of the
whole tissue; at the image edge an edge may lie outside the view). Precision is scored on
our events of such long edges between such cells: right when the truth lists the same pair with the
same kind within one frame. Writes
``benchmarks/results/t1.csv``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import synthetic
from segtopo._atomic import write_csv
from segtopo.track import find_t1, track

MIN_EDGE = 3.0


def _long_edge(events: pd.DataFrame, nb: pd.Series, window: int = 3) -> np.ndarray:
    """Is the pair's true edge >= MIN_EDGE px on one side of the change and absent on the other?

    The side where the edge exists: before a loss (frames t-window .. t-1), after a gain
    (t .. t+window-1). An edge shrinks gradually to a T1, so the frame next to the change
    always shows it short; a change of an edge that is never long is a four-fold vertex
    jittering, not a neighbour exchange anyone could see.
    """
    best = np.zeros(len(events))
    lost = (events["kind"] == "lost").to_numpy()
    for d in range(window):
        fr = np.where(lost, events["frame"] - 1 - d, events["frame"] + d)
        length = nb.reindex(pd.MultiIndex.from_arrays(
            [fr, events["track_a"], events["track_b"]])).to_numpy()
        best = np.fmax(best, np.nan_to_num(length))
    # ... and on the other side the true tissue has no edge at all (a 0.6 px edge that the
    # 1-px membrane of the label image hides is no change of the true neighbours)
    other = np.where(lost, events["frame"], events["frame"] - 1)
    absent = np.isnan(nb.reindex(pd.MultiIndex.from_arrays(
        [other, events["track_a"], events["track_b"]])).to_numpy())
    return (best >= MIN_EDGE) & absent


def _interior(events: pd.DataFrame, movie) -> np.ndarray:
    """Both cells wholly in view in the frames before and at the change.

    The true edge lengths are those of the whole Voronoi tissue; at the image edge a long
    edge may lie outside the view, where no label image shows it.
    """
    inner = movie.tracks.loc[~movie.tracks["is_border"].astype(bool), ["frame", "track_id"]]
    keys = set(zip(inner["frame"], inner["track_id"], strict=True))
    return np.array([all((f - d, c) in keys for d in (0, 1) for c in (a, b))
                     for f, a, b in zip(events["frame"], events["track_a"], events["track_b"],
                                        strict=True)], bool)


def _resolvable(movie, nb, window: int = 3) -> pd.DataFrame:
    """True T1 events of long edges whose new state holds for ``window - 1`` more frames."""
    t1 = movie.t1
    ok = _long_edge(t1, nb, window)
    last = int(movie.tracks["frame"].max())
    back = {(f, a, b) for f, a, b in zip(t1["frame"], t1["track_a"], t1["track_b"], strict=True)}
    holds = np.array([not any((f + d, a, b) in back for d in range(1, window))
                      and f + window - 1 <= last
                      for f, a, b in zip(t1["frame"], t1["track_a"], t1["track_b"], strict=True)])
    return t1[ok & holds & _interior(t1, movie)]


def _to_truth(res, movie) -> pd.DataFrame:
    ours = res.tracks[["frame", "label", "track_id"]]
    truth = movie.tracks[["frame", "label", "track_id"]].rename(columns={"track_id": "true_id"})
    m = ours.merge(truth, on=["frame", "label"])
    # one true id per track of ours (its most common one)
    lut = m.groupby("track_id")["true_id"].agg(lambda s: s.value_counts().index[0])
    return lut


def _match(ev: pd.DataFrame, ref: pd.DataFrame, tol: int = 1) -> np.ndarray:
    """For each row of ev: is the same (pair, kind) in ref within ``tol`` frames?"""
    keys = set(zip(ref["frame"], ref["track_a"], ref["track_b"], ref["kind"], strict=True))
    return np.array([any((f + d, a, b, k) in keys for d in range(-tol, tol + 1))
                     for f, a, b, k in zip(ev["frame"], ev["track_a"], ev["track_b"], ev["kind"],
                                           strict=True)], bool)


def main(seeds=range(6), persistences=(1, 2, 3, 4)):
    rows = []
    t0 = time.perf_counter()
    for seed in seeds:
        movie = synthetic.proliferating_timelapse((300, 360), n_frames=12, seed=seed, render=False)
        res = track(movie.labels)
        lut = _to_truth(res, movie)
        nb = movie.neighbors.set_index(["frame", "track_a", "track_b"])["length"]
        nb = nb[~nb.index.duplicated()]
        resolvable = _resolvable(movie, nb)
        for k in persistences:
            ev = find_t1(res.tracks, res.pairs, persistence=k)
            a, b = lut.reindex(ev["track_a"]).to_numpy(), lut.reindex(ev["track_b"]).to_numpy()
            mapped = pd.DataFrame({"frame": ev["frame"].to_numpy(),
                                   "track_a": np.fmin(a, b), "track_b": np.fmax(a, b),
                                   "kind": ev["kind"].to_numpy()}).dropna()
            mapped = mapped.astype({"track_a": np.int64, "track_b": np.int64})
            found = _match(resolvable, mapped)
            found2 = _match(resolvable, mapped, tol=2)
            mapped = mapped[_long_edge(mapped, nb) & _interior(mapped, movie)]  # scored
            right = _match(mapped, movie.t1)
            rows.append({"seed": seed, "persistence": k, "events": len(mapped),
                         "right": int(right.sum()), "true_resolvable": len(resolvable),
                         "found": int(found.sum()), "found_within_2": int(found2.sum())})
    t = pd.DataFrame(rows)
    g = t.groupby("persistence")[["events", "right", "true_resolvable", "found",
                                  "found_within_2"]].sum()
    g["precision"] = g["right"] / g["events"]
    g["recall"] = g["found"] / g["true_resolvable"]
    g["recall_within_2"] = g["found_within_2"] / g["true_resolvable"]
    print(g.round(3).to_string())
    print(f"({time.perf_counter() - t0:.0f} s)")
    out = Path(__file__).resolve().parent / "results" / "t1.csv"
    write_csv(out, g.reset_index())
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
