"""Tracking accuracy on synthetic time-lapses, scored with py-ctcmetrics (CTC TRA, DET, BC(1)).

Run: python benchmarks/bench_track_accuracy.py [n_seeds] [--flicker]  (default 6, about 6 minutes)

``--flicker`` renders the movies with junction flicker as real junctions show it: each
junction's brightness drawn per frame in [0.4, 1], and 6 % of the junctions faded to a tenth
for the frame (``proliferating_timelapse(junction_gain=(0.4, 1), junction_fade=0.06)``).

Each seed: ``synthetic.proliferating_timelapse((300, 360), n_frames=10, sigma_A=0.002,
sigma_lambda=0.5)`` (about 100 divisions), tracked (1) from its ground-truth labels and (2)
from its rendered noisy membrane images segmented by ``segtopo.segment.segment_stack``. The
ground truth itself is scored too (reference: must give 1.0). Division F1 allows one frame of
tolerance (CTC ``BC(1)``). Every division call is scored, and the confirmed ones alone (the
lineage of ``res_track.txt``; the synthetic cells do not round up, so divisions are
confirmed by persistence: ``track(..., division_evidence="persistence")``). Writes ``benchmarks/results/track_accuracy.csv``.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import pandas as pd

from segtopo import lineage, synthetic
from segtopo._atomic import write_csv
from segtopo.segment import segment_stack
from segtopo.track import track
from segtopo.track.folders import confirmed_lineage


def score(frames_iter, gt_dir, work):
    """Scores of every division call, and of the confirmed ones (``res_track.txt``)."""
    frames = []
    # synthetic cells divide without rounding up: confirmation by persistence
    res = track(frames_iter, on_frame=lambda t, f: frames.append(f), frame_ids="ctc",
                division_evidence="persistence")
    lineage.write_ctc(work / "all", frames, res.tracks)
    lineage.write_ctc(work / "confirmed", frames, confirmed_lineage(res.tracks, res.divisions))
    return (lineage.evaluate_ctc(work / "all", gt_dir),
            lineage.evaluate_ctc(work / "confirmed", gt_dir))


def main(n_seeds=6, flicker=False):
    extra = {"junction_gain": (0.4, 1.0), "junction_fade": 0.06} if flicker else {}
    rows = []
    for seed in range(n_seeds):
        m = synthetic.proliferating_timelapse((300, 360), n_frames=10, seed=seed,
                                              sigma_A=0.002, sigma_lambda=0.5, **extra)
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            lineage.write_ctc(tmp / "gt", list(m.track_id_frames()), m.tracks, ground_truth=True)
            lineage.write_ctc(tmp / "self", list(m.track_id_frames()), m.tracks)
            runs = {"ground truth (reference)": lineage.evaluate_ctc(tmp / "self", tmp / "gt")}
            for name, frames in (("GT labels", m.labels),
                                 ("noisy images", segment_stack(m.images))):
                every, confirmed = score(frames, tmp / "gt", tmp / name.replace(" ", "_"))
                runs[f"from {name}, all calls"] = every
                runs[f"from {name}, confirmed"] = confirmed
        for name, s in runs.items():
            rows.append({"seed": seed, "source": name, **s})
    table = pd.DataFrame(rows)
    for name, g in table.groupby("source", sort=False):
        tp, fp, fn = (int(g[f"division_{k}"].sum()) for k in ("tp", "fp", "fn"))
        f1 = 2 * tp / max(2 * tp + fp + fn, 1)
        print(f"{name:25s}: TRA {g['TRA'].mean():.4f}  DET {g['DET'].mean():.4f}  divisions "
              f"tp {tp} fp {fp} fn {fn}  precision {tp / max(tp + fp, 1):.3f}  recall "
              f"{tp / max(tp + fn, 1):.3f}  F1 {f1:.3f}")
    name = "track_accuracy_flicker.csv" if flicker else "track_accuracy.csv"
    out = Path(__file__).resolve().parent / "results" / name
    write_csv(out, table)
    print(f"wrote {out}")


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--flicker"]
    main(int(args[0]) if args else 6, flicker="--flicker" in sys.argv)
