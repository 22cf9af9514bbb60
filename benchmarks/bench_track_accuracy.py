"""Tracking accuracy on synthetic time-lapses, scored with py-ctcmetrics (CTC TRA, DET, BC(1)).

Run: python benchmarks/bench_track_accuracy.py [n_seeds] [--flicker] [--rounding]
[--evidence auto|mitotic|persistence] [--no-temporal]  (default 6 seeds, about 6 minutes)

``--flicker`` renders the movies with junction flicker as real junctions show it: each
junction's brightness drawn per frame in [0.4, 1], and 6 % of the junctions faded to a tenth
for the frame (``proliferating_timelapse(junction_gain=(0.4, 1), junction_fade=0.06)``).
``--rounding`` gives the mothers mitotic rounding (``mitotic_rounding=ROUNDING``: 1.4, 2 and
3 x their area in the three frames before the division, as far as the tissue's structure
allows). ``--evidence`` is the division evidence of ``track`` (default persistence: the
synthetic mothers rarely reach the 2.5 x of the mitotic evidence). ``--no-temporal`` segments
the images frame by frame (``segment_stack(temporal=False)``), the baseline of the temporal
layer.

Each seed: ``synthetic.proliferating_timelapse((300, 360), n_frames=10, sigma_A=0.002,
sigma_lambda=0.5)`` (about 100 divisions), tracked (1) from its ground-truth labels and (2)
from its rendered noisy membrane images segmented by ``segtopo.segment.segment_stack``. The
ground truth itself is scored too (reference: must give 1.0). Division F1 allows one frame of
tolerance (CTC ``BC(1)``). Every division call is scored, and the confirmed ones alone (the
lineage of ``res_track.txt``; the synthetic cells do not round up, so divisions are
confirmed by persistence: ``track(..., division_evidence="persistence")``). Writes
``benchmarks/results/track_accuracy.csv``.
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

ROUNDING = (1.4, 2.0, 3.0)
FLICKER = {"junction_gain": (0.4, 1.0), "junction_fade": 0.06}


def score(frames_iter, gt_dir, work, evidence="persistence"):
    """Scores of every division call, and of the confirmed ones (``res_track.txt``)."""
    frames = []
    res = track(frames_iter, on_frame=lambda t, f: frames.append(f), frame_ids="ctc",
                division_evidence=evidence)
    lineage.write_ctc(work / "all", frames, res.tracks)
    lineage.write_ctc(work / "confirmed", frames, confirmed_lineage(res.tracks, res.divisions))
    return (lineage.evaluate_ctc(work / "all", gt_dir),
            lineage.evaluate_ctc(work / "confirmed", gt_dir))


def main(n_seeds=6, flicker=False, rounding=False, evidence=None, temporal=True):
    extra = dict(FLICKER) if flicker else {}
    if rounding:
        extra["mitotic_rounding"] = ROUNDING
    if evidence is None:  # the synthetic rounding is too weak for the mitotic evidence
        evidence = "persistence"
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
                                 ("noisy images", segment_stack(m.images,
                                                                temporal=temporal))):
                every, confirmed = score(frames, tmp / "gt", tmp / name.replace(" ", "_"),
                                         evidence)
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
    name = "track_accuracy" + ("_rounding" if rounding else "") + ("_flicker" if flicker else "")
    if evidence != "persistence":
        name += f"_{evidence}"
    if not temporal:
        name += "_frame_by_frame"
    out = Path(__file__).resolve().parent / "results" / f"{name}.csv"
    write_csv(out, table.assign(evidence=evidence, temporal=temporal))
    print(f"wrote {out}")


if __name__ == "__main__":
    argv = sys.argv[1:]
    ev = argv[argv.index("--evidence") + 1] if "--evidence" in argv else None
    args = [a for a in argv if not a.startswith("--") and a != ev]
    main(int(args[0]) if args else 6, flicker="--flicker" in argv,
         rounding="--rounding" in argv, evidence=ev, temporal="--no-temporal" not in argv)
