"""Measure the features behind segtopo._kind on every kind of file the project reads.

Prints, per file: the detected kind, the number of values, flatness (fraction of equal
4-adjacent pixel pairs), the mean size of the 4-connected regions of equal non-zero value,
the time of the test, and for label images the outside labels found (label, size, edge
contact). Reads sample_images/ and, when present, ../shared/data/.

    python benchmarks/measure_kinds.py
"""

from __future__ import annotations

import glob
import time
from pathlib import Path

import numpy as np

from segtopo import _kind, io

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


def files():
    pats = [ROOT / "sample_images" / "**" / "*.tif", DATA / "**" / "*.tif",
            DATA / "**" / "*.png"]
    out = []
    for pat in pats:
        out += sorted(Path(p) for p in glob.glob(str(pat), recursive=True))
    # one raw embryo frame and two ilastik frames are enough of those
    keep = []
    for f in out:
        if f.parent.name in ("image_data", "ilastik_data") and not any(
                s in f.name for s in ("20000", "20013")):
            continue
        if f.name.startswith("PREVIEW"):
            continue
        keep.append(f)
    return keep


def main():
    print(f"{'file':58s} {'kind':9s} {'values':>7s} {'flat':>5s} {'px/reg':>7s} "
          f"{'ms':>5s}  outside")
    for f in files():
        frame = next(io.iter_frames(f))
        t0 = time.perf_counter()
        g = _kind.detect_kind(f)
        ms = 1e3 * (time.perf_counter() - t0)
        a = _kind._crop(frame)
        vals = np.unique(a).size
        flat = 0.5 * (np.mean(a[:, 1:] == a[:, :-1]) + np.mean(a[1:] == a[:-1]))
        rpv = _kind._pixels_per_region(a)
        out = ""
        if g.kind == "labels":
            outs = []
            for t, lab in enumerate(io.iter_label_frames(f)):
                o = _kind.outside_labels(lab)
                if o:
                    outs.append(f"t{t}: " + "; ".join(f"{lb} ({d})" for lb, d in o))
                if t >= 7:
                    break
            out = " | ".join(outs) or "none"
        name = str(f.relative_to(ROOT.parent))[-58:]
        print(f"{name:58s} {g.kind:9s} {vals:7d} {flat:5.2f} {rpv:7.1f} {ms:5.0f}  {out}")


if __name__ == "__main__":
    main()
