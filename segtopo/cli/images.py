"""``segtopo segment`` and ``segtopo measure``: images -> labels -> cell tables."""

from __future__ import annotations

import argparse
from pathlib import Path

from segtopo._validate import InputError
from segtopo.cli._inputs import add_kind_option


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
    p.add_argument("--axes", default=None,
                   help="axes of the file, e.g. TYX or TZYX (a 3-D file without axis metadata "
                   "is read as TYX)")
    p.add_argument("--channel", type=int, default=0, metavar="N",
                   help="channel to segment in a multi-channel file (default 0)")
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
    add_kind_option(p, "'raw' segments whatever the file looks like")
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
    m.add_argument("--background", type=int, default=None, metavar="N",
                   help="label of the outside region besides 0 (e.g. 1); default: a label much "
                   "bigger than a cell running along the image edge is found and treated as "
                   "outside (--background 0: every label is a cell)")
    m.add_argument("--min-contact", type=int, default=1,
                   help="pixel contacts needed for two cells to be neighbours (default 1)")
    m.add_argument("--pixel-size", type=float, default=None, help="microns per pixel")
    m.add_argument("--axes", default=None, help="axes of a label stack, e.g. TYX")
    m.add_argument("--cedh", type=Path, default=None, help="also write the CEDH table here")
    m.add_argument("--figures", type=Path, default=None,
                   help="folder for the polygon-class overlay (first frame) and CEDH figure")
    add_kind_option(m, "'labels' reads it as labels, 'membrane' as a skeleton")
    m.set_defaults(func=_measure)


def _segment(args: argparse.Namespace) -> int:
    import numpy as np

    from segtopo import io, segment
    from segtopo._progress import progress
    from segtopo.cli import _inputs
    from segtopo.cli._inputs import about

    cmd = "segment"
    _inputs.check_outputs(cmd, [args.output], [args.image, args.correction, args.mask])
    info = io.image_info(args.image, axes=args.axes)
    _inputs.describe_read(info, cmd, channel=args.channel)
    guess = _inputs.resolve_kind(args.image, ("raw", "membrane"), command=cmd, kind=args.kind,
                                 axes=args.axes)
    extra = {}
    if guess.kind == "membrane" and guess.membrane_value is not None:
        if guess.thin:
            raise InputError(
                f"{args.image}: looks like {guess.why}: it is already segmented (a skeleton is "
                f"read as it is, never re-segmented): measure it with 'segtopo measure "
                f"{args.image} -o cells.csv' (or --kind raw to segment it anyway)")
        dark = guess.membrane_value < int(np.max(next(io.iter_frames(args.image, axes=args.axes,
                                                                      channel=args.channel))))
        _inputs.say(cmd, f"{args.image}: looks like {guess.why}: segmented with the membrane = "
                    f"{guess.membrane_value}" + (" (darker than the cells: inverted)" if dark
                                                else ""))
        if dark:
            extra["invert"] = True
    pixel_size = args.pixel_size or info.pixel_size
    diameter = args.cell_diameter
    if args.cell_diameter_um is not None:
        if not pixel_size:
            raise InputError(
                f"{args.image}: --cell-diameter-um needs the pixel size; the file does not "
                "say it: add --pixel-size"
            )
        diameter = args.cell_diameter_um / pixel_size
    if args.correction is not None:
        extra["correction"] = io.read_image(args.correction)
    if args.mask is not None:
        extra["mask"] = io.read_image(args.mask) != 0
    if args.invert and guess.kind != "membrane":  # a mask's polarity is known from its values
        extra["invert"] = True
    if args.no_edge_slivers:
        extra["edge_slivers"] = False
    frames = io.iter_frames(args.image, axes=args.axes, projection=args.projection,
                            channel=args.channel)
    def labelled():
        for n, frame in enumerate(progress(frames, total=info.n_frames, label=cmd)):
            with about(args.image):
                labels = segment.segment(frame, cell_diameter=diameter, **extra)
            n_cells = int(labels.max(initial=0))
            if n_cells == 0:
                raise InputError(_no_cells(args, frame, n, diameter, extra))
            if n_cells >= 2**16:
                raise InputError(
                    f"{args.image}: frame {n} has {n_cells} cells, more than a 16-bit "
                    "label TIFF holds; split the image into tiles"
                )
            if n == 0:
                _check_diameter(args, labels, diameter, frame, extra)
            yield labels

    shape = (info.shape[info.axes.index("Y")], info.shape[info.axes.index("X")])
    io.write_label_frames(args.output, labelled(), n_frames=info.n_frames, shape=shape,
                          pixel_size=pixel_size, frame_interval=info.frame_interval)
    n = info.n_frames
    print(f"wrote {args.output} ({n} frame{'s' if n > 1 else ''})")
    return 0


def _estimate(frame, extra) -> str:
    from segtopo import segment

    try:
        d = segment.estimate_cell_diameter(frame, invert=extra.get("invert", False))
    except InputError:
        return ""
    return f" (estimated from the image: {d:.0f} px)"


def _no_cells(args, frame, n, diameter, extra) -> str:
    h, w = frame.shape
    if args.cell_diameter is not None or args.cell_diameter_um is not None:
        return (f"{args.image}: frame {n} has no cells with a cell diameter of {diameter:g} px "
                f"(the image is {h} x {w} px): the diameter is too large; give the diameter of "
                f"a typical cell in pixels{_estimate(frame, extra)}, or leave it out to "
                "estimate it")
    return (f"{args.image}: frame {n} has no cells; check that it shows bright membranes (or "
            "pass --invert) and give --cell-diameter")


def _check_diameter(args, labels, diameter, frame, extra) -> None:
    """Warn when the cells found are far from the diameter the user gave."""
    import numpy as np

    if diameter is None:
        return
    area = np.bincount(labels.ravel())[1:]
    area = area[area > 0]
    found = 2.0 * np.sqrt(np.median(area) / np.pi)
    if 0.5 <= found / diameter <= 2.0:
        return
    from segtopo.cli._inputs import say

    say("segment", f"{args.image}: the median cell found is {found:.1f} px across, far from the "
        f"cell diameter given ({diameter:g} px); the segmentation is probably wrong: give the "
        f"diameter of a typical cell in pixels{_estimate(frame, extra)}, or leave it out",
        level="warning")


def _measure(args: argparse.Namespace) -> int:
    from segtopo import io, stats, topology
    from segtopo._atomic import save_figure, write_csv
    from segtopo._progress import progress
    from segtopo.cli import _inputs

    cmd = "measure"
    _inputs.check_outputs(cmd, [args.output, args.cedh, args.figures], [args.labels])
    if not args.labels.exists():
        raise InputError(f"{args.labels}: no such file or folder; check the path")
    pixel_size = args.pixel_size
    n_frames = None
    if args.labels.is_file():
        info = io.image_info(args.labels, axes=args.axes)
        _inputs.describe_read(info, cmd)
        n_frames = info.n_frames
        if pixel_size is None:
            pixel_size = info.pixel_size
    guess = _inputs.check_frame_kind(args.labels, ("labels", "membrane"), command=cmd,
                                     kind=args.kind, axes=args.axes)
    if guess.kind == "membrane":
        if not guess.thin and args.kind == "auto":
            raise _inputs.membrane_error(args.labels, guess, cmd)
        frames = _skeleton_frames(args, guess)
    else:
        frames = io.iter_label_frames(args.labels, axes=args.axes,
                                      background=args.background or 0)
    frames = _inputs.without_outside(frames, background=args.background, path=args.labels,
                                     command=cmd)
    background = _inputs.background_for(args.background)
    first = None
    tables = []
    for t, labels in enumerate(progress(frames, total=n_frames, label=cmd)):
        cells = topology.cell_table(labels, background=background,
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
    if n_int == 0:
        _inputs.say(cmd, f"{args.labels}: no interior cell (each of the {len(cells)} cells "
                    "touches the image edge or the outside of the tissue), so the CEDH is "
                    "empty (a larger field of view has some)", level="warning")
    return 0


def _skeleton_frames(args, guess):
    """Frames of a membrane skeleton file read as labels (cells = the other value)."""
    import numpy as np

    from segtopo import io
    from segtopo.cli._inputs import say

    value = guess.membrane_value
    if args.kind == "auto":
        say("measure", f"{args.labels}: looks like {guess.why}: read as a skeleton (cells = "
            f"the 4-connected regions between the membranes of value {value})")
    for frame in io.iter_frames(args.labels, axes=args.axes):
        if value is None:  # --kind membrane: the rarer value is the membrane
            vals, counts = np.unique(frame, return_counts=True)
            value = vals[np.argmin(counts)]
        yield io.labels_from_skeleton(np.where(frame == value, 255, 0).astype(np.uint8),
                                      source=args.labels)
