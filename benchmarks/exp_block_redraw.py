"""Experiment (not the default): redraw the 2 x 2 blocks the raw image resolves.

A 2 x 2 block of four labels (four cells meeting at one point, no pair across it touching)
is always flagged ambiguous (README "Ambiguous vertices"). Here its four edges are fitted on
the raw image as ``segment(return_vertices=True)`` fits a short contact's
(:func:`segtopo.segment.vertices._fit_vertices`, diagonal p-s as A-B, q-r as C-D); when the
fitted short edge is at least 3 standard errors from zero, one block pixel is relabelled so
that the pair the image shows touches (:func:`segtopo.segment.vertices._redraw_vertex`),
and the vertex decisions are made again on the redrawn labels. Compared in one run with the
default (``segment(image, return_vertices=True)``) on the family of
``bench_segment_family.py`` and on the embryo frames 0 and 1 (``eval_embryo.py``).

Run: python benchmarks/exp_block_redraw.py [--seeds 2] [--only NAME ...] [--no-embryo]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_segment_family as BF  # noqa: E402
import eval_embryo as EE  # noqa: E402

from segtopo import segment as seg  # noqa: E402
from segtopo.segment import frame as SF  # noqa: E402
from segtopo.segment import vertices as V  # noqa: E402
from segtopo.segment._shared import _blur  # noqa: E402


def blocks(lab: np.ndarray, codes: np.ndarray, top: int):
    """2 x 2 blocks of four distinct cells whose diagonal pairs touch nowhere.

    Returns (y, x) of each block's top-left pixel and its labels p q / r s.
    """
    p, q, r, s = lab[:-1, :-1], lab[:-1, 1:], lab[1:, :-1], lab[1:, 1:]
    ok = (p > 0) & (q > 0) & (r > 0) & (s > 0)
    ok &= (p != q) & (p != r) & (p != s) & (q != r) & (q != s) & (r != s)
    y, x = np.nonzero(ok)
    p, q, r, s = (v[y, x].astype(np.int64) for v in (p, q, r, s))
    free = ~V._has_pair(codes, p, s, top + 1) & ~V._has_pair(codes, q, r, top + 1)
    return y[free], x[free], p[free], q[free], r[free], s[free]


def redraw_blocks(lab: np.ndarray, image: np.ndarray, diameter: float, k: float = 3.0):
    """``lab`` with the 2 x 2 blocks the image resolves (>= k se) redrawn; and the count."""
    g = _blur(np.ascontiguousarray(image, dtype=np.float32), max(0.7, V._RAW_SIGMA * diameter))
    contacts = V._sorted_contacts(lab)
    top = contacts[5]
    y, x, p, q, r, s = blocks(lab, contacts[2], top)
    if not len(y):
        return lab, 0
    abcd = np.c_[p, s, np.minimum(q, r), np.maximum(q, r)]
    shift, se = V._fit_vertices(lab, g, abcd, np.c_[y + 0.5, x + 0.5], diameter, contacts)
    length, length_se = shift / V._SHIFT_PER_PX, se / V._SHIFT_PER_PX
    sure = np.isfinite(shift) & (np.abs(length) >= k * length_se)
    out = lab.copy()
    n = 0
    for i in np.flatnonzero(sure):
        ps = length[i] < 0  # the image draws the short edge between p and s
        join, other = ((p[i], s[i]), (q[i], r[i])) if ps else ((q[i], r[i]), (p[i], s[i]))
        y0, x0 = max(0, y[i] - 2), max(0, x[i] - 2)
        sub = out[y0 : y[i] + 4, x0 : x[i] + 4]
        core = np.zeros(sub.shape, bool)
        core[y[i] - y0 : y[i] - y0 + 2, x[i] - x0 : x[i] - x0 + 2] = True
        if len(np.unique(sub[core])) != 4:  # an earlier block took these pixels
            continue
        new = V._redraw_vertex(sub, core, (*other, *join), True)
        if new is not None:
            sub[...] = new
            n += 1
    return out, n


def redrawn(image):
    lab = seg.segment(image)
    raw = np.asarray(image, dtype=np.float32)
    out, _ = redraw_blocks(lab, raw, SF._label_diameter(lab))
    return out, V._vertex_decisions(out, raw, SF._label_diameter(out))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--only", nargs="*")
    ap.add_argument("--no-embryo", action="store_true")
    args = ap.parse_args(argv)
    methods = {"default": lambda image: seg.segment(image, return_vertices=True),
               "redraw": redrawn}
    conds = [c for c in BF.conditions() if not args.only or c.name in args.only]
    table = BF.run(conds, args.seeds, methods=methods, progress=False)
    cols = ["f1", "exact", "exact_unflagged_raw", "flagged_raw", "cedh_l1"]
    wide = table.pivot(index="condition", columns="method", values=cols)
    order = [c.name for c in conds]
    wide = wide.loc[order]
    pd.set_option("display.width", 200)
    print(wide.round(3).to_string())
    d = wide.xs("redraw", axis=1, level=1) - wide.xs("default", axis=1, level=1)
    print("\nredraw - default, mean over the family:")
    print(d.mean().round(4).to_string())
    print("conditions where redraw loses exact_unflagged_raw:",
          [c for c in d.index if d.loc[c, "exact_unflagged_raw"] < -1e-9] or "none")
    print("conditions where redraw loses f1:",
          [c for c in d.index if d.loc[c, "f1"] < -1e-9] or "none")
    if args.no_embryo:
        return 0
    import tifffile

    folder = ROOT.parent / "shared" / "data" / "embryo_epidermis"
    if not folder.is_dir():
        print("no embryo data")
        return 0
    for frame in (0, 1):
        raw = tifffile.imread(folder / "image_data" / f"CropStack2000{frame}.tif")
        manual = tifffile.imread(folder / "first_few_frames" / f"Segment_0_00{frame}.tif")
        want, _ = EE.cedh_fractions(manual, background=1)
        for name, method in methods.items():
            labels, vertices = method(raw)
            f1, *_ = EE.f1_score(labels, manual)
            got, _ = EE.cedh_fractions(labels)
            extra = EE.class_agreement(labels, vertices, manual)
            print(f"embryo frame {frame} {name:8s} F1 {f1:.4f} CEDH L1 "
                  f"{np.abs(got - want).sum():.4f} agree {extra['agree']:.3f} unflagged raw "
                  f"{extra['agree_unflagged_raw']:.3f} flagged raw {extra['flagged_raw']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
