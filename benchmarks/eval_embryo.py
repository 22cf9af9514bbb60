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
* for ``segtopo``, the per-cell class agreement with the manual labels over the manual
  interior cells matched one-to-one, overall and over the cells left unflagged by the
  label-only ambiguity rule and by the raw-image rule (``class_agreement``), with the
  flagged shares;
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
    ours, theirs, n_pred, n_true = matches(pred, manual, outside=outside, iou=iou)
    tp = len(ours)
    return 2 * tp / (n_pred + n_true), tp, n_pred, n_true


def matches(pred, manual, *, outside=1, iou=0.5):
    """One-to-one matches at IoU: (our labels, manual labels, our cells, manual cells)."""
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
    hit = m[r, c] >= iou
    return pu[pu > 0][r[hit]], gu[gu > 0][c[hit]], len(pa), len(ga)


def class_agreement(labels, vertices, manual, *, outside=1):
    """Per-cell class agreement with the manual labels, and the flagged shares.

    Over the manual interior cells matched one-to-one at IoU >= 0.5: ``agree`` (our class
    = the manual class), and the same over the cells our label-only rule (``_labels``) /
    raw-image rule (``_raw``) leaves unflagged; ``flagged_*``: share of our interior cells
    flagged ``ambiguous_vertex``.
    """
    ours, theirs, _, _ = matches(labels, manual, outside=outside)
    mine = topology.cell_table(labels).set_index("label")
    raw = topology.cell_table(labels, vertices=vertices).set_index("label")
    truth = topology.cell_table(manual, background=outside).set_index("label")
    keep = ~truth.is_border.loc[theirs].to_numpy()
    ours, theirs = ours[keep], theirs[keep]
    same = mine.n_neighbors.loc[ours].to_numpy() == truth.n_neighbors.loc[theirs].to_numpy()
    out = {"agree": same.mean()}
    interior = ~mine.is_border
    for rule, t in (("labels", mine), ("raw", raw)):
        free = ~t.ambiguous_vertex.loc[ours].to_numpy()
        out[f"agree_unflagged_{rule}"] = same[free].mean()
        out[f"flagged_{rule}"] = t.ambiguous_vertex[interior].mean()
    out["manual_flagged"] = truth.ambiguous_vertex[~truth.is_border].mean()
    return out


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
    methods = {"segtopo": lambda image: seg.segment(image, return_vertices=True),
               "naive": naive}
    rows = []
    for frame in (0, 1):
        raw = tifffile.imread(folder / "image_data" / f"CropStack2000{frame}.tif")
        manual = tifffile.imread(folder / "first_few_frames" / f"Segment_0_00{frame}.tif")
        want, n_manual = cedh_fractions(manual, background=1)
        for name, method in methods.items():
            t = time.perf_counter()
            labels = method(raw)
            dt = time.perf_counter() - t
            labels, vertices = labels if isinstance(labels, tuple) else (labels, None)
            extra = {} if vertices is None else class_agreement(labels, vertices, manual)
            f1, tp, n_pred, n_true = f1_score(labels, manual)
            got, n_interior = cedh_fractions(labels)
            l1 = float(np.abs(got - want).sum())
            rows.append(dict(frame=frame, method=name, f1=f1, matched=tp, cells=n_pred,
                             manual_cells=n_true, cedh_l1=l1, interior=n_interior,
                             manual_interior=n_manual, seconds=dt,
                             **{f"p{k}": got[k - 4] for k in range(4, 10)},
                             **{f"manual_p{k}": want[k - 4] for k in range(4, 10)}, **extra))
            print(f"frame {frame} {name:8s} F1 {f1:.3f} ({tp}/{n_pred} ours, {n_true} manual)"
                  f"  CEDH L1 {l1:.3f} (interior {n_interior} vs {n_manual})  {dt:.2f} s")
            if extra:
                print("    class agreement {agree:.3f}; unflagged: label-only rule "
                      "{agree_unflagged_labels:.3f} (flagged {flagged_labels:.2f}), raw-image "
                      "rule {agree_unflagged_raw:.3f} (flagged {flagged_raw:.2f}); manual "
                      "flagged {manual_flagged:.2f}".format(**extra))
    out = write_csv(ROOT / "benchmarks" / "results" / "embryo_accuracy.csv", pd.DataFrame(rows))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
