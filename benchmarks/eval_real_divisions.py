"""Divisions on the real movies, scored against what the eye sees.

Run: python benchmarks/eval_real_divisions.py [--from-embryo OUTDIR]

* Embryo epidermis (21 frames): the stack is segmented (``segment_stack``) and tracked with
  the defaults, and the divisions of interior mothers are scored against
  ``benchmarks/data/embryo_divisions_by_eye.csv``: every interior call of an earlier run
  (171) was looked at on the raw frames three before to two after it, and the events
  judged true (43: a mother that grows to 2-6 x an ordinary cell and rounds, two daughters
  with a new edge) or unsure (16) were listed with their frame (first frame of the
  daughters) and the mother's position. That list is our judgement, not a ground truth
  made by the data's authors. A call matches an event within 1 frame and 25 px (about one
  mitotic radius); several calls at one event count once (the tracker sometimes reports a
  real division two or three times). Precision = events found (true or unsure) / (events
  found + calls at no event); recall = true events found / true events.
* Wing disc (both 16-bit stacks, 11 frames): how many divisions, how many with interior
  mothers, and whether the visible division (frame 9, mother at (56, 119) in the
  projection, (35, 136) in the registered stack) is found.

Prints both for all division calls and for the confirmed ones, and writes
``benchmarks/results/real_divisions.csv``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent
DATA = ROOT.parent.parent / "shared" / "data"
if not DATA.is_dir():
    DATA = Path("/work/shared/data")


def score(calls: pd.DataFrame, events: pd.DataFrame, *, tol_frames=1, radius=25.0) -> dict:
    """Match calls (frame, y, x) to by-eye events (frame, y, x, verdict); see the docstring."""
    ev = events.reset_index(drop=True)
    hit = np.zeros(len(ev), bool)
    false_calls = 0
    for c in calls.itertuples():
        dist = np.hypot(ev["y"] - c.y, ev["x"] - c.x).to_numpy()
        ok = (dist <= radius) & ((ev["frame"] - c.frame).abs().to_numpy() <= tol_frames)
        if ok.any():
            hit[np.flatnonzero(ok)[np.argmin(dist[ok])]] = True
        else:
            false_calls += 1
    true = (ev["verdict"] == "true").to_numpy()
    found = int(hit.sum())
    return {"calls": len(calls), "events_found": found, "true_found": int(hit[true].sum()),
            "true_events": int(true.sum()), "calls_at_no_event": false_calls,
            "precision": found / max(found + false_calls, 1),
            "recall": hit[true].sum() / max(true.sum(), 1)}


def _track(frames):
    from segtopo.segment import segment_stack
    from segtopo.track import track

    return track(segment_stack(frames)).divisions


def embryo(from_dir=None) -> list[dict]:
    import tifffile

    events = pd.read_csv(ROOT / "data" / "embryo_divisions_by_eye.csv")
    if from_dir:
        div = pd.read_csv(Path(from_dir) / "divisions.csv")
        if "confirmed" not in div.columns:
            from segtopo.track.evidence import division_evidence

            div = division_evidence(pd.read_csv(Path(from_dir) / "tracks.csv"), div)
        div = div.astype({"confirmed": bool})
    else:
        files = sorted((DATA / "embryo_epidermis" / "image_data").glob("CropStack*.tif"))
        div = _track(np.stack([tifffile.imread(f) for f in files]))
    interior = div[~div["mother_is_border"].astype(bool)]
    rows = []
    for name, calls in (("all calls", interior), ("confirmed", interior[interior["confirmed"]])):
        s = score(calls, events)
        rows.append({"movie": "embryo", "divisions": name, **s})
        print(f"embryo, interior, {name:9s}: {s['calls']:3d} calls, {s['events_found']} events "
              f"found ({s['true_found']}/{s['true_events']} true), {s['calls_at_no_event']} "
              f"calls at no event: precision {s['precision']:.3f}, recall {s['recall']:.3f}")
    return rows


def wing() -> list[dict]:
    import tifffile

    rows = []
    # the visible division: frame 9, the mother at (56, 119) in the projection and at
    # (35, 136) in the registered stack (the same 1,441 px cell, moved by the registration)
    for stack, (vy, vx) in (("derived_ProjIm_TYX.tif", (56, 119)),
                            ("derived_RegIm_TYX.tif", (35, 136))):
        div = _track(tifffile.imread(DATA / "wing_disc_16bit_timelapse" / stack))
        for name, d in (("all calls", div), ("confirmed", div[div["confirmed"]])):
            interior = d[~d["mother_is_border"].astype(bool)]
            visible = bool((((d["frame"] - 9).abs() <= 1)
                            & (np.hypot(d["y"] - vy, d["x"] - vx) <= 15)).any())
            rows.append({"movie": stack, "divisions": name, "calls": len(d),
                         "interior": len(interior), "visible_found": visible})
            print(f"wing {stack}, {name:9s}: {len(d)} divisions, {len(interior)} interior "
                  f"mothers, visible division found: {visible}")
    return rows


def main():
    from segtopo._atomic import write_csv

    t0 = time.perf_counter()
    src = sys.argv[sys.argv.index("--from-embryo") + 1] if "--from-embryo" in sys.argv else None
    rows = embryo(src) + wing()
    write_csv(ROOT / "results" / "real_divisions.csv", pd.DataFrame(rows))
    print(f"({time.perf_counter() - t0:.0f} s) wrote {ROOT / 'results' / 'real_divisions.csv'}")


if __name__ == "__main__":
    main()
