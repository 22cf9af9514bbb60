"""Segmentation over a family of imaging conditions, with the naive baseline in the same run.

Issue 13: defaults must hold on images they were not tuned on. Every condition changes one
thing from a base case (relaxed Voronoi tissue, 20-px cells, SNR 4, PSF sigma 1 px, 1-px
membrane, mild uneven illumination, uint16), or a few things together for the notum-like,
embryo-like and foreign-generator-like cases. Every image has cells cut by all four edges.

Conditions: cell size 10-40 px; size mixtures (power diagrams with 10 % of cells of 3 x the
area, and a log-normal spread of areas); SNR 2-16; blur sigma 0.5-3 px; membrane width
1-4 px; strong uneven illumination (as a gain field, and as fewer photons); 8-bit; 8-bit
posterised to 17 grey levels; bright cytoplasmic puncta.

Per condition and method (``segtopo``: ``segment(image)`` with its defaults;
``naive``: Gaussian smoothing sigma = 1.5 px x D / 14, h-minima of depth 2 % of the smoothed
range, ``skimage.segmentation.watershed``; D estimated by ``estimate_cell_diameter`` for
both), pooled over the seeds:

* ``f1``: cell F1, one-to-one matches at IoU > 0.5 (over the pixels of true cells: the true
  membrane, label 0, which touching cells cover, is left out); true cells smaller than a quarter of
  the median true cell (slivers of cells outside the view, 1-3 px deep) are not scored, and
  neither is a predicted cell matching one or lying mostly on them; ``f1_edge`` /
  ``f1_inner``: the same for true cells whose centroid lies within one diameter of the
  image edge / further in;
* ``exact``: interior true cells (not cut by the edge) whose matched cell has the true
  number of neighbours; ``exact_unflagged``: the same over the cells whose matched cell is
  not flagged ``ambiguous_vertex`` (unmatched cells count as misses); ``flagged``: the share
  flagged; ``exact_edge``: ``exact_unflagged`` for interior cells within one diameter of
  the edge. These flag from the label image alone (``cell_table(labels)``, what
  ``segtopo measure`` does without the raw image); ``exact_unflagged_raw`` /
  ``flagged_raw``: the same with the raw image's vertex decisions
  (``segment(image, return_vertices=True)`` -> ``cell_table(labels, vertices=...)``, what
  ``segtopo segment`` + ``segtopo measure`` do), in the same run (naive: label-only);
* ``cedh_l1``: sum over classes 4..9 of |CEDH of our interior cells - true CEDH|.

Truth classes: exact Voronoi geometry (``synthetic.voronoi_tissue``); for the mixtures, a
3 x finer raster of the power diagram. Results: ``benchmarks/results/segment_family.csv``
(one row per condition, method) and a printed table.

Run: python benchmarks/bench_segment_family.py [--seeds 2] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import ndimage as ndi
from scipy import sparse
from scipy.spatial import cKDTree

from segtopo import segment as seg
from segtopo import synthetic, topology
from segtopo._atomic import write_csv

ROOT = Path(__file__).resolve().parents[1]
CLASSES = np.arange(4, 10)


# --------------------------------------------------------------------------- tissues


@dataclass
class Truth:
    labels: np.ndarray  # (Y, X) int, 0 = membrane
    n_neighbors: np.ndarray  # per label (index = label), true class
    is_border: np.ndarray  # per label, cut by the image edge


def voronoi_truth(shape, diameter, seed, membrane_width=1.0) -> Truth:
    t = synthetic.voronoi_tissue(shape, cell_diameter=diameter, seed=seed,
                                 membrane_width=membrane_width)
    top = int(t.labels.max()) + 1
    n = np.zeros(top, np.int64)
    border = np.ones(top, bool)
    n[t.truth.label] = t.truth.n_neighbors
    border[t.truth.label] = t.truth.is_border
    return Truth(t.labels, n, border)


def _power_labels(points, weights, ys, xs):
    """Power-diagram cell of each (y, x): argmin |x - p|^2 - w, by lifting to 3-D."""
    lift = np.sqrt(weights.max() - weights + 1e-9)
    tree = cKDTree(np.c_[points, lift])
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    _, idx = tree.query(np.c_[yy.ravel(), xx.ravel(), np.zeros(yy.size)])
    return idx.reshape(yy.shape)


def mixed_truth(shape, diameter, seed, *, large_fraction=0.1, large_factor=3.0,
                spread=0.0, fine=3) -> Truth:
    """A power-diagram tissue whose cells have target areas: a share of large cells
    (``large_factor`` x the area) and / or a log-normal spread; truth from a finer raster."""
    rng = np.random.default_rng(seed)
    pad = 2.0 * diameter * np.sqrt(large_factor)
    y0, y1, x0, x1 = -pad, shape[0] - 1 + pad, -pad, shape[1] - 1 + pad
    a0 = np.pi * diameter**2 / 4
    factor = np.where(rng.random(100000) < large_fraction, large_factor, 1.0)
    factor *= np.exp(spread * rng.standard_normal(factor.size) - spread**2 / 2)
    n = int(round((y1 - y0) * (x1 - x0) / (a0 * factor.mean())))
    target = a0 * factor[:n]
    pts = np.c_[rng.uniform(y0, y1, n), rng.uniform(x0, x1, n)]
    w = target / np.pi
    ys, xs = np.arange(y0, y1 + 1), np.arange(x0, x1 + 1)
    for _ in range(12):  # Lloyd steps, with weights pushed towards the target areas
        lab = _power_labels(pts, w, ys, xs).ravel()
        area = np.bincount(lab, minlength=n).astype(float)
        yy, xx = np.meshgrid(ys, xs, indexing="ij")
        cy = np.bincount(lab, yy.ravel(), minlength=n) / np.maximum(area, 1)
        cx = np.bincount(lab, xx.ravel(), minlength=n) / np.maximum(area, 1)
        alive = area > 0
        pts[alive] = np.c_[cy, cx][alive]
        w = w + 0.5 * (target - np.maximum(area, 1)) / np.pi
    off = (np.arange(fine) - fine // 2) / fine
    fy = (np.arange(shape[0])[:, None] + off).ravel()
    fx = (np.arange(shape[1])[:, None] + off).ravel()
    fine_lab = _power_labels(pts, w, fy, fx) + 1
    labels = fine_lab[fine // 2 :: fine, fine // 2 :: fine]
    top = int(fine_lab.max()) + 1
    pairs = topology.neighbor_pairs(fine_lab)
    n_nb = np.bincount(np.r_[pairs.label_a, pairs.label_b], minlength=top)
    border = np.zeros(top, bool)
    border[np.unique(np.r_[labels[0], labels[-1], labels[:, 0], labels[:, -1]])] = True
    uniq, inv = np.unique(labels, return_inverse=True)
    compact = (inv.reshape(labels.shape) + 1).astype(np.int32)
    return Truth(compact, np.r_[0, n_nb[uniq]], np.r_[True, border[uniq]])


# --------------------------------------------------------------------------- degradations


def posterise(image, levels=17):
    """Quantise to ``levels`` grey levels spread over the image's own range."""
    f = image.astype(np.float64)
    lo, hi = f.min(), f.max()
    q = np.round((f - lo) / max(hi - lo, 1e-12) * (levels - 1))
    return (lo + q * (hi - lo) / (levels - 1)).astype(image.dtype)


def gain_field(image, seed, low=0.25):
    """Multiply by a smooth illumination gain from ``low`` to 1 (a tilted plane + vignette),
    as a microscope's uneven excitation applied to the recorded counts."""
    rng = np.random.default_rng(seed + 991)
    yy, xx = np.indices(image.shape, dtype=float)
    yy, xx = yy / image.shape[0] - 0.5, xx / image.shape[1] - 0.5
    ang = rng.uniform(0, 2 * np.pi)
    g = -(np.cos(ang) * yy + np.sin(ang) * xx) - 1.0 * (yy**2 + xx**2)
    g = low + (1 - low) * (g - g.min()) / (g.max() - g.min())
    return np.clip(np.rint(image * g), 0, np.iinfo(image.dtype).max).astype(image.dtype)


def puncta(image, labels, seed, per_cell=2.0, brightness=1.5, sigma=1.2):
    """Bright cytoplasmic puncta: Gaussian spots ``brightness`` x the membrane contrast,
    ``per_cell`` per cell on average, at least 3 px inside a cell."""
    rng = np.random.default_rng(seed + 7)
    f = image.astype(np.float64)
    mem = ndi.binary_dilation(labels == 0) | (ndi.maximum_filter(labels, 3)
                                              != ndi.minimum_filter(labels, 3))
    contrast = np.median(f[mem]) - np.median(f[~mem])
    inside = np.flatnonzero(ndi.distance_transform_edt(~mem) >= 3)
    k = int(per_cell * labels.max())
    spots = np.zeros(image.shape)
    spots.ravel()[rng.choice(inside, size=min(k, inside.size), replace=False)] = 1.0
    spots = ndi.gaussian_filter(spots, sigma) * (2 * np.pi * sigma**2)
    out = f + brightness * contrast * spots * rng.uniform(0.5, 1.5)
    return np.clip(np.rint(out), 0, np.iinfo(image.dtype).max).astype(image.dtype)


# --------------------------------------------------------------------------- conditions


@dataclass
class Condition:
    name: str
    group: str
    diameter: float = 20.0
    shape: tuple = (320, 384)
    noise: float = 0.25
    blur: float = 1.0
    membrane: float = 1.0
    illumination: float = 0.3
    membrane_variation: float = 0.2
    dtype: str = "uint16"
    junction_gain: tuple | None = None  # per-junction brightness factor range (render_membrane)
    mixture: dict | None = None
    post: tuple = field(default_factory=tuple)  # "gain", "posterise", "puncta"

    def truth(self, seed) -> Truth:
        shape = tuple(max(s, int(round(k * self.diameter))) for s, k in zip(self.shape, (15, 18),
                                                                            strict=True))
        if self.mixture is not None:
            return mixed_truth(shape, self.diameter, seed, **self.mixture)
        return voronoi_truth(shape, self.diameter, seed, self.membrane)

    def image(self, truth: Truth, seed) -> np.ndarray:
        img = synthetic.render_membrane(
            truth.labels, noise=self.noise, blur_sigma=self.blur,
            illumination=self.illumination, membrane_variation=self.membrane_variation,
            seed=seed, dtype=self.dtype, junction_gain=self.junction_gain)
        for step in self.post:
            if step == "gain":
                img = gain_field(img, seed)
            elif step == "posterise":
                img = posterise(img, 17)
            elif step == "puncta":
                img = puncta(img, truth.labels, seed)
        return img


def conditions() -> list[Condition]:
    c = [Condition("base", "base")]
    c += [Condition(f"size_{d}", "cell size", diameter=d) for d in (10, 14, 28, 40)]
    c += [Condition("mix_large_14", "mixture", diameter=14, mixture={"large_fraction": 0.1}),
          Condition("mix_large_22", "mixture", diameter=22, mixture={"large_fraction": 0.1}),
          Condition("mix_spread_20", "mixture", diameter=20,
                    mixture={"large_fraction": 0.0, "spread": 0.4})]
    c += [Condition(f"snr_{s}", "SNR", noise=1 / s) for s in (2, 3, 8, 16)]
    c += [Condition(f"blur_{b}", "blur", blur=b) for b in (0.5, 2.0, 3.0)]
    c += [Condition(f"membrane_{w}", "membrane width", membrane=w) for w in (2, 3, 4)]
    c += [Condition("illum_gain", "illumination", post=("gain",)),
          Condition("illum_photons", "illumination", illumination=0.7)]
    c += [Condition("uint8", "quantisation", dtype="uint8"),
          Condition("posterise_17", "quantisation", dtype="uint8", post=("posterise",)),
          Condition("puncta", "puncta", post=("puncta",))]
    c += [Condition("notum_like", "composite", diameter=14, noise=1 / 3, blur=1.2,
                    illumination=0.5, dtype="uint8"),
          # the real notum's failure (over-splitting noisy small cells): the same with the
          # membrane brightness varying +-50 % along the membranes
          Condition("notum_real_like", "composite", diameter=14, noise=1 / 3, blur=1.2,
                    illumination=0.5, dtype="uint8", membrane_variation=0.5),
          Condition("notum_real_snr_4", "composite", diameter=14, noise=1 / 4, blur=1.2,
                    illumination=0.5, dtype="uint8", membrane_variation=0.5),
          # ... and on 20-px cells, where the dim-membrane rule split them (session 8)
          Condition("uneven_snr_3", "composite", diameter=20, noise=1 / 3, blur=1.2,
                    illumination=0.5, dtype="uint8", membrane_variation=0.5),
          Condition("foreign_like", "composite", diameter=26, noise=1 / 8, illumination=0.5,
                    membrane_variation=0.5),
          Condition("foreign_per_edge", "composite", diameter=26, noise=1 / 8, illumination=0.5,
                    junction_gain=(0.5, 1.5)),
          Condition("embryo_like", "composite", diameter=22, blur=1.5, illumination=0.4)]
    return c


# --------------------------------------------------------------------------- methods


def naive(image):
    """Gaussian sigma 1.5 px x D / 14, h-minima of 2 % of the range, watershed."""
    from skimage import measure, morphology, segmentation

    f = image.astype(np.float64)
    d = seg.estimate_cell_diameter(f)
    s = ndi.gaussian_filter(f, max(1.0, 1.5 * d / 14))
    markers = measure.label(morphology.h_minima(s, 0.02 * (s.max() - s.min())))
    return segmentation.watershed(s, markers).astype(np.int32)


METHODS = {"segtopo": lambda image: seg.segment(image, return_vertices=True), "naive": naive}


# --------------------------------------------------------------------------- scoring


def _overlaps(gt, pred):
    """Overlap counts of true and predicted cells: ``(inter, ag, ap, ap_cells)``.

    ``ap_cells`` is each predicted cell's area on true cells: the true membrane (label 0)
    is left out of the IoU, since touching cells cover it by design (otherwise a small cell
    among 4-px membranes, covering half of its membrane, reads IoU < 0.5 however well it
    is drawn).
    """
    g = gt.ravel().astype(np.int64)
    p = pred.ravel().astype(np.int64)
    keep = (g > 0) & (p > 0)
    shape = (int(g.max()) + 1, int(p.max()) + 1)
    inter = sparse.coo_matrix((np.ones(int(keep.sum())), (g[keep], p[keep])), shape=shape)
    inter = inter.tocsr()
    ag = np.bincount(g, minlength=shape[0])
    ap = np.bincount(p, minlength=shape[1])
    ap_cells = np.bincount(p[g > 0], minlength=shape[1])
    return inter.tocoo(), ag, ap, ap_cells


def score(pred, truth: Truth, diameter, vertices=None) -> dict:
    """Counts for the F1, the class measures and the CEDH of one image (see the module doc).

    ``vertices``: the raw-image vertex decisions of ``pred``; the ``*_raw`` counts flag
    with them (without, they equal the label-only counts).
    """
    gt = truth.labels
    inter, ag, ap, ap_cells = _overlaps(gt, pred)
    iou = inter.data / (ag[inter.row] + ap_cells[inter.col] - inter.data)
    ok = iou > 0.5
    g_match = np.full(ag.size, -1)
    g_match[inter.row[ok]] = inter.col[ok]
    p_match = np.full(ap.size, -1)
    p_match[inter.col[ok]] = inter.row[ok]
    present = ag > 0
    present[0] = False
    med = np.median(ag[present])
    scored = present & (ag >= 0.25 * med)
    # a predicted cell lying mostly on unscored true cells (or off the cells) is not scored
    on_scored = np.bincount(inter.col, weights=inter.data * scored[inter.row], minlength=ap.size)
    p_present = ap > 0
    p_present[0] = False
    matched = p_match > 0
    p_scored = p_present & np.where(matched, scored[np.maximum(p_match, 0)],
                                    on_scored >= 0.5 * ap)
    h, w = gt.shape
    yy, xx = np.indices(gt.shape)
    flat = gt.ravel()
    cy = np.bincount(flat, yy.ravel(), minlength=ag.size) / np.maximum(ag, 1)
    cx = np.bincount(flat, xx.ravel(), minlength=ag.size) / np.maximum(ag, 1)
    near_edge = np.minimum.reduce([cy, cx, h - 1 - cy, w - 1 - cx]) < diameter
    pf = pred.ravel()
    py = np.bincount(pf, yy.ravel(), minlength=ap.size) / np.maximum(ap, 1)
    px = np.bincount(pf, xx.ravel(), minlength=ap.size) / np.maximum(ap, 1)
    p_edge = np.minimum.reduce([py, px, h - 1 - py, w - 1 - px]) < diameter
    p_edge[p_match > 0] = near_edge[p_match[p_match > 0]]  # a match is in its true cell's zone
    out = {}
    for zone, gz, pz in (("", np.ones_like(scored), np.ones_like(p_scored)),
                         ("_edge", near_edge, p_edge), ("_inner", ~near_edge, ~p_edge)):
        gs, ps = scored & gz, p_scored & pz
        tp = int((gs & (g_match > 0)).sum())
        out[f"tp{zone}"] = tp
        out[f"n_true{zone}"] = int(gs.sum())
        out[f"n_pred{zone}"] = int(ps.sum())
    cells = topology.cell_table(pred)
    n = np.zeros(ap.size, np.int64)
    amb = np.zeros(ap.size, bool)
    n[cells.label] = cells.n_neighbors
    amb[cells.label] = cells.ambiguous_vertex
    amb_raw = amb
    if vertices is not None:
        amb_raw = np.zeros(ap.size, bool)
        raw = topology.cell_table(pred, vertices=vertices)
        amb_raw[raw.label] = raw.ambiguous_vertex
    interior = present & ~truth.is_border
    lab = np.flatnonzero(interior)
    m = g_match[lab]
    right = (m > 0) & (n[np.maximum(m, 0)] == truth.n_neighbors[lab])
    flagged = (m > 0) & amb[np.maximum(m, 0)]
    flagged_raw = (m > 0) & amb_raw[np.maximum(m, 0)]
    edge = near_edge[lab]
    out.update(
        interior=int(lab.size), exact=int(right.sum()), flagged=int(flagged.sum()),
        exact_unflagged=int((right & ~flagged).sum()), unflagged=int((~flagged).sum()),
        exact_edge=int((right & ~flagged & edge).sum()),
        unflagged_edge=int((~flagged & edge).sum()),
        flagged_raw=int(flagged_raw.sum()),
        exact_unflagged_raw=int((right & ~flagged_raw).sum()),
        unflagged_raw=int((~flagged_raw).sum()),
    )
    ours = cells[~cells.is_border].n_neighbors.to_numpy()
    true = truth.n_neighbors[lab]
    out["hist_ours"] = np.array([(ours == k).sum() for k in CLASSES]) / max(ours.size, 1)
    out["hist_true"] = np.array([(true == k).sum() for k in CLASSES]) / max(true.size, 1)
    return out


def summarise(rows: list[dict]) -> dict:
    s = {k: sum(r[k] for r in rows) for k in rows[0] if not k.startswith("hist")}
    res = {}
    for zone in ("", "_edge", "_inner"):
        res[f"f1{zone}"] = 2 * s[f"tp{zone}"] / max(s[f"n_true{zone}"] + s[f"n_pred{zone}"], 1)
    res["exact"] = s["exact"] / max(s["interior"], 1)
    res["exact_unflagged"] = s["exact_unflagged"] / max(s["unflagged"], 1)
    res["flagged"] = s["flagged"] / max(s["interior"], 1)
    res["exact_edge"] = s["exact_edge"] / max(s["unflagged_edge"], 1)
    res["exact_unflagged_raw"] = s["exact_unflagged_raw"] / max(s["unflagged_raw"], 1)
    res["flagged_raw"] = s["flagged_raw"] / max(s["interior"], 1)
    ours = np.mean([r["hist_ours"] for r in rows], axis=0)
    true = np.mean([r["hist_true"] for r in rows], axis=0)
    res["cedh_l1"] = float(np.abs(ours - true).sum())
    res["interior_cells"] = s["interior"]
    res["true_cells"] = s["n_true"]
    return res


def run(conds, seeds, methods=METHODS, progress=True):
    rows = []
    for i, cond in enumerate(conds):
        per = {m: [] for m in methods}
        secs = {m: 0.0 for m in methods}
        for s in range(seeds):
            truth = cond.truth(s)
            image = cond.image(truth, s)
            for name, method in methods.items():
                t0 = time.perf_counter()
                pred = method(image)
                secs[name] += time.perf_counter() - t0
                pred, vertices = pred if isinstance(pred, tuple) else (pred, None)
                per[name].append(score(pred, truth, cond.diameter, vertices))
        for name in methods:
            rows.append(dict(condition=cond.name, group=cond.group, method=name,
                             **summarise(per[name]), seconds=secs[name] / seeds))
        if progress:
            a, b = rows[-len(methods)], rows[-1]
            print(f"[{i + 1}/{len(conds)}] {cond.name:14s} F1 {a['f1']:.3f} (naive {b['f1']:.3f})"
                  f"  exact {a['exact']:.3f} unflagged {a['exact_unflagged']:.3f} "
                  f"flagged {a['flagged']:.2f} | raw: unflagged "
                  f"{a['exact_unflagged_raw']:.3f} flagged {a['flagged_raw']:.2f}"
                  f"  L1 {a['cedh_l1']:.3f} (naive {b['cedh_l1']:.3f})"
                  f"  edge F1 {a['f1_edge']:.3f} inner {a['f1_inner']:.3f}", flush=True)
    return pd.DataFrame(rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--only", nargs="*", help="condition names to run (default: all)")
    ap.add_argument("--out", type=Path,
                    default=ROOT / "benchmarks" / "results" / "segment_family.csv")
    args = ap.parse_args(argv)
    conds = [c for c in conditions() if not args.only or c.name in args.only]
    table = run(conds, args.seeds)
    wide = table.pivot(index="condition", columns="method")
    worse = [c for c in wide.index if wide.loc[c, ("f1", "segtopo")] < wide.loc[c, ("f1", "naive")]]
    print(f"conditions where segtopo's F1 is below the naive baseline: {worse or 'none'}")
    out = write_csv(args.out, table)
    print(f"wrote {out}")
    print(markdown(table))
    return 0


def markdown(table: pd.DataFrame) -> str:
    """The README table: one row per condition, segtopo with the naive baseline beside it."""
    ours = table[table.method == "segtopo"].set_index("condition")
    base = table[table.method == "naive"].set_index("condition")
    lines = ["| condition | F1 (naive) | F1 edge / inner | exact class | exact, unflagged: "
             "raw image (label-only) | flagged: raw image (label-only) | CEDH L1 (naive) |",
             "|---|---|---|---|---|---|---|"]
    for c in ours.index:
        o, b = ours.loc[c], base.loc[c]
        mark = " **<**" if o.f1 < b.f1 else ""
        lines.append(f"| {c} | {o.f1:.3f} ({b.f1:.3f}){mark} | {o.f1_edge:.3f} / {o.f1_inner:.3f} "
                     f"| {o.exact:.3f} | {o.exact_unflagged_raw:.3f} ({o.exact_unflagged:.3f}) "
                     f"| {o.flagged_raw:.2f} ({o.flagged:.2f}) "
                     f"| {o.cedh_l1:.3f} ({b.cedh_l1:.3f}) |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
