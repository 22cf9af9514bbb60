"""Accuracy of segtopo.segment on the real embryo epidermis against its manual labels.

Data: ``../shared/data/embryo_epidermis`` (raw frames ``image_data/CropStack2000N.tif``,
manual labels ``first_few_frames/Segment_0_00N.tif`` for N = 0, 1; label 1 = outside,
cells touch directly).

For each frame and each method this prints and writes (``benchmarks/results/
embryo_accuracy.csv``):

* F1 of cell matching: a predicted cell matches a manual cell at IoU >= 0.5, matches are
  one-to-one (linear assignment); the manual label 1 and our label 0 are not cells (their
  pixels still count in the IoU denominators, so a predicted cell spilling into the
  outside is penalised);
* CEDH L1: sum over classes 4..9 of |fraction(ours) - fraction(manual)|, both from
  ``segtopo.topology.cell_table`` + ``segtopo.stats.cedh`` (interior cells: border cells,
  touching the image edge or the outside, are left out).

Methods: ``segtopo`` (``segment(image)`` with its defaults, cell size estimated from the
image) and ``naive`` (Gaussian sigma 2 px, h-minima of depth 2 % of the intensity range,
``skimage.segmentation.watershed``; no other preprocessing).

Run: python benchmarks/eval_embryo.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import sparse
from scipy.optimize import linear_sum_assignment

from segtopo import segment as seg
from segtopo import stats, topology
from segtopo._atomic import write_csv

ROOT = Path(__file__).resolve().parents[1]


def f1_score(pred, manual, *, outside=1, iou=0.5):
    """F1, true positives, predicted cells, manual cells (one-to-one matching at IoU)."""
    p = pred.ravel().astype(np.int64)
    g = manual.ravel().astype(np.int64)
    g = np.where(g == outside, 0, g)
    pu, pi = np.unique(p, return_inverse=True)
    gu, gi = np.unique(g, return_inverse=True)
    inter = sparse.coo_matrix((np.ones(p.size), (pi, gi)), shape=(len(pu), len(gu))).tocsr()
    inter = inter[pu > 0][:, gu > 0].tocoo()
    pa = np.bincount(pi, minlength=len(pu))[pu > 0]
    ga = np.bincount(gi, minlength=len(gu))[gu > 0]
    score = inter.data / (pa[inter.row] + ga[inter.col] - inter.data)
    ok = score >= iou
    m = sparse.coo_matrix((score[ok], (inter.row[ok], inter.col[ok])),
                          shape=(len(pa), len(ga))).toarray()
    r, c = linear_sum_assignment(-m)
    tp = int((m[r, c] >= iou).sum())
    return 2 * tp / (len(pa) + len(ga)), tp, len(pa), len(ga)


def cedh_fractions(labels, *, background=0):
    cells = topology.cell_table(labels, background=background)
    table = stats.cedh(cells)
    table = table[table["frame"] == -1].set_index("n_neighbors")["fraction"]
    return np.array([table.get(k, 0.0) for k in range(4, 10)]), int((~cells.is_border).sum())


def naive(image):
    from skimage import filters, measure, morphology, segmentation

    s = filters.gaussian(image.astype(float), 2)
    markers = measure.label(morphology.h_minima(s, 0.02 * (s.max() - s.min())))
    return segmentation.watershed(s, markers).astype(np.int32)


def main(argv=None):
    import tifffile

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    args = ap.parse_args(argv)
    folder = args.data / "embryo_epidermis"
    if not folder.is_dir():
        print(f"no data at {folder}")
        return 1
    methods = {"segtopo": seg.segment, "naive": naive}
    rows = []
    for frame in (0, 1):
        raw = tifffile.imread(folder / "image_data" / f"CropStack2000{frame}.tif")
        manual = tifffile.imread(folder / "first_few_frames" / f"Segment_0_00{frame}.tif")
        want, n_manual = cedh_fractions(manual, background=1)
        for name, method in methods.items():
            t = time.perf_counter()
            labels = method(raw)
            dt = time.perf_counter() - t
            f1, tp, n_pred, n_true = f1_score(labels, manual)
            got, n_interior = cedh_fractions(labels)
            l1 = float(np.abs(got - want).sum())
            rows.append(dict(frame=frame, method=name, f1=f1, matched=tp, cells=n_pred,
                             manual_cells=n_true, cedh_l1=l1, interior=n_interior,
                             manual_interior=n_manual, seconds=dt,
                             **{f"p{k}": got[k - 4] for k in range(4, 10)},
                             **{f"manual_p{k}": want[k - 4] for k in range(4, 10)}))
            print(f"frame {frame} {name:8s} F1 {f1:.3f} ({tp}/{n_pred} ours, {n_true} manual)"
                  f"  CEDH L1 {l1:.3f} (interior {n_interior} vs {n_manual})  {dt:.2f} s")
    out = write_csv(ROOT / "benchmarks" / "results" / "embryo_accuracy.csv", pd.DataFrame(rows))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
