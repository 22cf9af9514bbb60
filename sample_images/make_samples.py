"""Regenerate ``sample_images/`` from :mod:`segtopo.synthetic` (deterministic; never edit by hand).

Run ``python sample_images/make_samples.py`` from anywhere. It rewrites the three
sub-folders described in ``sample_images/README.md``:

- ``timelapse/``: a raw membrane time-lapse (T, Y, X) uint16 with ImageJ metadata and its
  ground truth (labels, tracks, divisions, T1 events, the division law);
- ``hand_corrected/``: one membrane image and its Tissue Analyzer hand-corrected skeleton;
- ``correction_example/``: a raw image, labels with three typical segmentation errors,
  and the correction mask that fixes them (1 = paint membrane / split, 2 = erase
  membrane / merge, 3 = seed).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy import ndimage as ndi
from skimage.draw import line as draw_line

from segtopo import synthetic
from segtopo._atomic import write_csv, write_json, write_tiff

HERE = Path(__file__).resolve().parent
PIXEL_SIZE_UM = 0.25
FRAME_INTERVAL_S = 300.0
OWNED = ("timelapse", "hand_corrected", "correction_example")


def _imagej_kwargs(axes: str, *, finterval: float | None = None) -> dict:
    meta = {"axes": axes, "unit": "um"}
    if finterval is not None:
        meta["finterval"] = finterval
    return {
        "imagej": True,
        "resolution": (1 / PIXEL_SIZE_UM, 1 / PIXEL_SIZE_UM),
        "metadata": meta,
    }


def _clean(folder: Path) -> None:
    """Remove the files a previous run wrote (only generated kinds of file)."""
    if not folder.is_dir():
        return
    for p in sorted(folder.rglob("*"), reverse=True):
        if p.is_file() and p.suffix in {".tif", ".csv", ".json"}:
            p.unlink()
        elif p.is_dir() and not any(p.iterdir()):
            p.rmdir()


def make_timelapse(out: Path) -> dict:
    """Write the raw time-lapse and its ground truth into ``out``."""
    movie = synthetic.proliferating_timelapse(
        (300, 360),
        n_frames=8,
        cell_diameter=32.0,
        sigma_A=0.003,
        sigma_lambda=0.35,
        drift=(0.5, 0.8),
        motility=0.6,
        seed=2026,
    )
    write_tiff(out / "membrane.tif", movie.images,
               **_imagej_kwargs("TYX", finterval=FRAME_INTERVAL_S))
    write_tiff(out / "labels.tif", movie.labels.astype(np.uint16),
               **_imagej_kwargs("TYX", finterval=FRAME_INTERVAL_S))
    write_csv(out / "tracks.csv", movie.tracks)
    write_csv(out / "divisions.csv", movie.divisions)
    write_csv(out / "t1.csv", movie.t1)
    write_json(out / "law.json", movie.law)
    return {
        "frames": movie.labels.shape[0],
        "cells_per_frame": float(round(movie.tracks.groupby("frame").size().mean(), 1)),
        "divisions": len(movie.divisions),
        "t1": len(movie.t1),
    }


def make_hand_corrected(out: Path) -> dict:
    """Write a membrane image and its Tissue Analyzer hand-corrected skeleton."""
    tissue = synthetic.voronoi_tissue((256, 320), cell_diameter=24.0, relax=2, seed=7)
    image = synthetic.render_membrane(tissue.labels, seed=7)
    write_tiff(out / "tissue.tif", image, **_imagej_kwargs("YX"))
    # Tissue Analyzer: 8-bit, membrane 255, cells = 4-connected regions of 0
    skeleton = np.where(tissue.labels == 0, 255, 0).astype(np.uint8)
    write_tiff(out / "tissue" / "handCorrection.tif", skeleton, compression=None)
    write_csv(out / "truth.csv", tissue.truth)
    return {"cells": len(tissue.truth)}


def _membrane_between(labels, a, b):
    """Membrane pixels whose 3x3 neighbourhood holds cells a and b and no other cell."""
    zero = labels == 0
    near_a = ndi.binary_dilation(labels == a, np.ones((3, 3), bool))
    near_b = ndi.binary_dilation(labels == b, np.ones((3, 3), bool))
    other = ndi.binary_dilation((labels > 0) & (labels != a) & (labels != b),
                                np.ones((3, 3), bool))
    return zero & near_a & near_b & ~other


def _split_line(labels, cell, angle):
    """Pixels of a straight 1-px line through the centroid of ``cell``, inside the cell."""
    ys, xs = np.nonzero(labels == cell)
    cy, cx = ys.mean(), xs.mean()
    r = 2 * np.sqrt(len(ys))
    y0, x0 = cy - r * np.sin(angle), cx - r * np.cos(angle)
    y1, x1 = cy + r * np.sin(angle), cx + r * np.cos(angle)
    rr, cc = draw_line(int(round(y0)), int(round(x0)), int(round(y1)), int(round(x1)))
    ok = (rr >= 0) & (rr < labels.shape[0]) & (cc >= 0) & (cc < labels.shape[1])
    mask = np.zeros(labels.shape, bool)
    mask[rr[ok], cc[ok]] = True
    return mask & (labels == cell), (cy, cx)


def make_correction_example(out: Path) -> dict:
    """Write a raw image, labels with three errors, and the correction mask fixing them."""
    tissue = synthetic.voronoi_tissue((200, 240), cell_diameter=26.0, relax=3, seed=11)
    labels = tissue.labels
    image = synthetic.render_membrane(labels, seed=11)
    truth = tissue.truth
    inner = truth[~truth.is_border & (truth.min_edge_length > 4)]
    centre = np.array(labels.shape) / 2
    # three well-separated interior cells near the centre, picked deterministically
    order = inner.assign(
        r=np.hypot(inner.y - centre[0], inner.x - centre[1])
    ).sort_values("r")
    chosen = []
    for row in order.itertuples():
        if all(np.hypot(row.y - c.y, row.x - c.x) > 70 for c in chosen):
            chosen.append(row)
        if len(chosen) == 3:
            break
    merged_cell, split_cell, seeded_cell = (int(c.label) for c in chosen)

    wrong = labels.copy()
    correction = np.zeros(labels.shape, np.uint8)
    next_label = int(labels.max()) + 1

    # error 1, under-segmentation: merged_cell swallowed its longest-edge neighbour
    pairs = tissue.pairs
    mine = pairs[(pairs.label_a == merged_cell) | (pairs.label_b == merged_cell)]
    best = mine.sort_values("length").iloc[-1]
    partner = int(best.label_b if best.label_a == merged_cell else best.label_a)
    between = _membrane_between(labels, merged_cell, partner)
    wrong[(labels == partner) | between] = merged_cell
    correction[between] = 1  # paint membrane: split here

    # errors 2 and 3, over-segmentation: a spurious membrane line through a cell
    for cell, fix in ((split_cell, 2), (seeded_cell, 3)):
        cut, (cy, cx) = _split_line(labels, cell, angle=0.6 + 0.9 * fix)
        wrong[cut] = 0
        parts, n = ndi.label(wrong == cell)
        sizes = np.bincount(parts.ravel())[1:]
        wrong[parts == (np.argsort(sizes)[0] + 1)] = next_label  # the smaller fragment
        next_label += 1
        if fix == 2:
            # erase membrane: merge the fragments (the stroke stays inside the cell, so
            # it touches the two fragments only)
            correction[cut & ndi.binary_erosion(labels == cell, np.ones((3, 3), bool))] = 2
        else:
            # a seed stroke across both fragments (perpendicular to the cut)
            stroke, _ = _split_line(labels, cell, angle=0.6 + 0.9 * fix + np.pi / 2)
            stroke = ndi.binary_dilation(stroke, np.ones((3, 3), bool))
            stroke &= ndi.binary_erosion(labels == cell, np.ones((3, 3), bool))
            correction[stroke] = 3

    write_tiff(out / "raw.tif", image, **_imagej_kwargs("YX"))
    write_tiff(out / "labels_with_errors.tif", wrong.astype(np.uint16))
    write_tiff(out / "correction.tif", correction)
    write_tiff(out / "labels_truth.tif", labels.astype(np.uint16))
    errors = {
        "merged": [merged_cell, partner],
        "split": split_cell,
        "seeded": seeded_cell,
        "cells_truth": int(labels.max()),
        "cells_with_errors": len(np.unique(wrong[wrong > 0])),
        "note": "label values refer to labels_truth.tif; mask values: 1 = paint membrane "
        "(split), 2 = erase membrane (merge), 3 = seed (one cell per connected stroke)",
    }
    write_json(out / "errors.json", errors)
    return errors


def main() -> int:
    """Rewrite every generated sub-folder of ``sample_images/``."""
    for name in OWNED:
        _clean(HERE / name)
    summary = {
        "timelapse": make_timelapse(HERE / "timelapse"),
        "hand_corrected": make_hand_corrected(HERE / "hand_corrected"),
        "correction_example": make_correction_example(HERE / "correction_example"),
    }
    total = sum(p.stat().st_size for p in HERE.rglob("*") if p.is_file())
    for k, v in summary.items():
        print(f"{k}: {v}")
    print(f"sample_images/ total {total / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
