"""``segtopo segment`` and ``segtopo measure``: images -> labels -> cell tables."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from segtopo._validate import InputError


def register(sub) -> None:
    """Add the ``segment`` and ``measure`` subcommands."""
    p = sub.add_parser(
        "segment",
        help="membrane image(s) -> label image(s) by watershed",
        description="Segment a membrane image or a T/Z stack into cells (0 = membrane). "
        "A stack gives a (T, Y, X) label stack, written frame by frame.",
    )
    p.add_argument("image", type=Path, help="TIFF / OME-TIFF / ImageJ stack / PNG")
    p.add_argument("-o", "--output", type=Path, required=True, help="output label TIFF")
    p.add_argument("--cell-diameter", type=float, default=None,
                   help="expected cell diameter in pixels (estimated from the image if omitted)")
    p.add_argument("--cell-diameter-um", type=float, default=None,
                   help="expected cell diameter in microns (needs a pixel size)")
    p.add_argument("--pixel-size", type=float, default=None,
                   help="microns per pixel (overrides the file's metadata)")
    p.add_argument("--axes", default=None, help="axes of the file, e.g. TYX or TZYX")
    p.add_argument("--projection", default="max", choices=["max", "mean"],
                   help="how a Z-stack is reduced to a surface image")
    p.add_argument("--correction", type=Path, default=None,
                   help="manual-correction mask (same shape as one frame; see README)")
    p.add_argument("--mask", type=Path, default=None,
                   help="tissue mask image (non-zero = tissue); outside becomes background")
    p.add_argument("--invert", action="store_true",
                   help="membrane is dark on bright cytoplasm")
    p.add_argument("--no-edge-slivers", action="store_true",
                   help="leave slivers of cells mostly outside the view to the cell across "
                   "their membrane (as annotations that draw them as outside do)")
    p.set_defaults(func=_segment)

    m = sub.add_parser(
        "measure",
        help="labels -> per-cell table (neighbours, border flags) and CEDH",
        description="Measure a label image, a (T, Y, X) label stack, a folder of label "
        "frames or a Tissue Analyzer folder: one row per cell and frame.",
    )
    m.add_argument("labels", type=Path,
                   help="label image / stack / folder / Tissue Analyzer folder")
    m.add_argument("-o", "--output", type=Path, required=True, help="output CSV (cells)")
    m.add_argument("--background", type=int, default=0,
                   help="label of the outside region besides 0 (e.g. 1)")
    m.add_argument("--min-contact", type=int, default=1,
                   help="pixel contacts needed for two cells to be neighbours (default 1)")
    m.add_argument("--pixel-size", type=float, default=None, help="microns per pixel")
    m.add_argument("--axes", default=None, help="axes of a label stack, e.g. TYX")
    m.add_argument("--cedh", type=Path, default=None, help="also write the CEDH table here")
    m.add_argument("--figures", type=Path, default=None,
                   help="folder for the polygon-class overlay (first frame) and CEDH figure")
    m.set_defaults(func=_measure)


def _segment(args: argparse.Namespace) -> int:
    import sys

    from segtopo import io, segment
    from segtopo._atomic import atomic_path
    from segtopo.cli import about

    info = io.image_info(args.image, axes=args.axes)
    pixel_size = args.pixel_size or info.pixel_size
    diameter = args.cell_diameter
    if args.cell_diameter_um is not None:
        if not pixel_size:
            raise InputError(
                f"{args.image}: --cell-diameter-um needs the pixel size; the file does not "
                "say it: add --pixel-size"
            )
        diameter = args.cell_diameter_um / pixel_size
    extra = {}
    if args.correction is not None:
        extra["correction"] = io.read_image(args.correction)
    if args.mask is not None:
        extra["mask"] = io.read_image(args.mask) != 0
    if args.invert:
        extra["invert"] = True
    if args.no_edge_slivers:
        extra["edge_slivers"] = False
    frames = io.iter_frames(args.image, axes=args.axes, projection=args.projection)
    import tifffile

    n = 0
    with atomic_path(args.output) as tmp, tifffile.TiffWriter(tmp) as tw:
        for frame in frames:
            with about(args.image):
                labels = segment.segment(frame, cell_diameter=diameter, **extra)
            if labels.max(initial=0) == 0:
                raise InputError(
                    f"{args.image}: frame {n} has no cells; check that it shows bright "
                    "membranes (or pass --invert) and give --cell-diameter"
                )
            if labels.max(initial=0) >= 2**16:
                raise InputError(
                    f"{args.image}: frame {n} has {labels.max()} cells, more than a 16-bit "
                    "label TIFF holds; split the image into tiles"
                )
            tw.write(labels.astype(np.uint16), contiguous=True)
            n += 1
            print(f"\rsegment: frame {n}/{info.n_frames}", end="", file=sys.stderr)
    print(file=sys.stderr)
    print(f"wrote {args.output} ({n} frame{'s' if n > 1 else ''})")
    return 0


def _measure(args: argparse.Namespace) -> int:
    from segtopo import io, stats, topology
    from segtopo._atomic import save_figure, write_csv

    pixel_size = args.pixel_size
    if pixel_size is None and args.labels.is_file():
        pixel_size = io.image_info(args.labels, axes=args.axes).pixel_size
    first = None
    tables = []
    for t, labels in enumerate(io.iter_label_frames(args.labels, axes=args.axes,
                                                    background=args.background)):
        cells = topology.cell_table(labels, background=args.background,
                                    min_contact=args.min_contact, pixel_size=pixel_size, frame=t)
        if len(cells) == 0:
            raise InputError(
                f"{args.labels}: frame {t} has no cells (only 0 / background); check that it "
                "is a label image and that --background is right"
            )
        if first is None:
            first = (labels, cells)
        tables.append(cells)
    import pandas as pd

    cells = pd.concat(tables, ignore_index=True)
    write_csv(args.output, cells)
    table = stats.cedh(cells)
    if args.cedh is not None:
        write_csv(args.cedh, table)
    if args.figures is not None:
        from segtopo.figures import images as fig_images

        labels, c0 = first
        save_figure(args.figures / "polygon_classes.png",
                    fig_images.plot_polygon_overlay(None, labels, c0))
        save_figure(args.figures / "cedh.png", fig_images.plot_cedh(table))
    pooled = table[table["frame"] == -1]
    n_int = int(pooled["count"].sum())
    print(f"wrote {args.output}: {len(cells)} cells in {len(tables)} frame(s), "
          f"{n_int} interior")
    print("CEDH (interior, pooled): " + ", ".join(
        f"{int(r.n_neighbors)}: {r.fraction:.3f}" for r in pooled.itertuples()))
    return 0
