"""``segtopo export``: tracks -> GEFF, TrackMate XML, CTC; labels -> Tissue Analyzer.

The source of the tracks is one stack's output folder of ``segtopo track`` / ``segtopo
run`` or an EpiCure output folder.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

FORMATS = ("geff", "trackmate", "ctc", "ta")


def register(sub) -> None:
    """Add the ``export`` subcommand."""
    p = sub.add_parser(
        "export",
        help="tracks -> GEFF, TrackMate XML or CTC; labels -> Tissue Analyzer folders",
        description="Write the tracks of SOURCE in an exchange format. SOURCE is one stack's "
        "output folder of `segtopo track` / `segtopo run` (the folder holding tracks.csv) or "
        "an EpiCure output folder (<movie>_labels.tif, usually epics/). --format geff writes "
        "a GEFF zarr group (one node per cell and frame, edges = links in time including "
        "mother-to-daughter links; read by motile-tracker, ultrack, laptrack, trackastra); "
        "trackmate writes a TrackMate XML that Fiji opens (one spot per cell and frame, one "
        "track per lineage); ctc writes a Cell Tracking Challenge folder (maskTTT.tif + "
        "res_track.txt). --format ta takes label images (a file, a stack or a track folder) "
        "and writes FOLDER/<name>/handCorrection.tif per frame for Tissue Analyzer.",
    )
    p.add_argument("source", type=Path, metavar="SOURCE",
                   help="track folder (tracks.csv), EpiCure folder, or labels (for ta)")
    p.add_argument("--format", required=True, choices=FORMATS, dest="fmt",
                   help="geff, trackmate, ctc or ta")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="PATH",
                   help="OUT.geff, OUT.xml, or a folder (ctc, ta)")
    p.add_argument("--pixel-size", type=float, default=None, metavar="UM",
                   help="microns per pixel (default: from the tracks' micron columns)")
    p.add_argument("--frame-interval", type=float, default=None, metavar="S",
                   help="seconds per frame (default: from sigma.csv's per-hour rates)")
    p.add_argument("--axes", default=None, help="axes of a label stack for ta, e.g. TYX")
    p.set_defaults(func=_export)


def _ta(args: argparse.Namespace) -> str:
    import numpy as np

    from segtopo import io

    src = args.source
    if src.is_dir() and (src / "tracks.csv").is_file():
        masks = sorted(src.glob("mask*.tif"))
        frames = (io.read_labels(m) for m in masks)
        names = [m.stem for m in masks]
    else:
        from segtopo._kind import require_kind

        require_kind(src, "labels", command="export --format ta", axes=args.axes)
        n = io.image_info(src, axes=args.axes).n_frames if src.is_file() else None
        frames = io.iter_label_frames(src, axes=args.axes)
        stem = src.name.split(".")[0]
        names = None if n is None else ([stem] if n == 1 else
                                        [f"{stem}_{t:03d}" for t in range(n)])
    from segtopo._kind import outside_labels

    count, outside = 0, set()
    for t, labels in enumerate(frames):
        name = names[t] if names is not None else f"frame_{t:03d}"
        # the outside of the tissue (a label far larger than a cell along the image edge) is
        # drawn as membrane-free background, as Tissue Analyzer has it, not as one huge cell
        found = [lab for lab, _ in outside_labels(labels)]
        if found:
            outside.update(found)
            labels = np.where(np.isin(labels, found), found[0], labels)
        io.write_tissue_analyzer(args.output, name, labels,
                                 background=found[0] if found else 0)
        count += 1
    if outside:
        print(f"segtopo export: {args.source}: label(s) {sorted(outside)} look like the outside "
              "of the tissue and were written as background", file=sys.stderr)
    return f"{count} Tissue Analyzer image folder(s) <name>/handCorrection.tif"


def _tracks_source(args: argparse.Namespace):
    """(tracks, divisions, pixel_size, frame_interval, shape, n_frames, name, movie).

    ``movie`` is the EpiCure label movie, None for a segtopo track folder.
    """
    from segtopo._validate import InputError, check_positive
    from segtopo.exchange import epicure, read_trackdir

    src = args.source
    px = None if args.pixel_size is None else check_positive(args.pixel_size,
                                                             name="--pixel-size")
    dt = None if args.frame_interval is None else check_positive(args.frame_interval,
                                                                 name="--frame-interval")
    if src.is_dir() and not (src / "tracks.csv").is_file() and epicure.find_epicure(src):
        from segtopo import io

        ep = epicure.read_epicure(src, pixel_size=px)
        info = io.image_info(ep.labels_path)
        return (ep.tracks, ep.divisions, px, dt, info.shape[-2:], info.n_frames,
                ep.labels_path.name[:-len("_labels.tif")], ep.labels_path)
    if not src.exists():
        raise InputError(f"{src}: no such file or folder; check the path")
    td = read_trackdir(src)
    return (td.tracks, td.divisions, px or td.pixel_size, dt or td.frame_interval, td.shape,
            td.n_frames, td.name, None)


def _ctc(out: Path, src: Path, tracks, movie) -> str:
    import shutil

    import numpy as np

    from segtopo import _columns as C
    from segtopo import lineage
    from segtopo._atomic import atomic_path

    if movie is None:  # a segtopo track folder holds its CTC lineage already: copy it
        masks = sorted(src.glob("mask*.tif"))
        if not masks or not (src / "res_track.txt").is_file():
            from segtopo._validate import InputError

            raise InputError(f"{src}: holds no CTC masks (maskTTT.tif) and res_track.txt; "
                             "run `segtopo track` again to write them")
        for m in [*masks, src / "res_track.txt"]:
            with atomic_path(out / m.name) as tmp:
                shutil.copyfile(m, tmp)
    else:  # EpiCure: masks whose values are the CTC labels (tracks with gaps are split)
        from segtopo.exchange.epicure import iter_label_movie

        t = lineage._ctc_labels(tracks)
        digits = max(3, len(str(int(tracks[C.FRAME].max())))) if len(tracks) else 3
        for k, frame in enumerate(iter_label_movie(movie)):
            rows = t[tracks[C.FRAME] == k]
            lut = np.zeros(int(frame.max(initial=0)) + 1, np.int64)
            lut[tracks.loc[rows.index, C.LABEL].to_numpy(np.int64)] = rows["ctc_label"]
            lineage.write_ctc_frame(out, k, lut[frame], digits=digits)
        lineage.write_ctc_tracks(out / "res_track.txt", lineage.ctc_table(tracks))
    table = lineage.validate_ctc(out)
    return f"a Cell Tracking Challenge lineage ({len(table)} tracks)"


def _outlines(src: Path, tracks, movie, cell_outlines):
    """Cell outlines from the label images beside the tracks (None when there are none)."""
    from segtopo import io

    if movie is not None:  # EpiCure: the label movie's values are the track ids = labels
        from segtopo.exchange.epicure import iter_label_movie

        return cell_outlines(iter_label_movie(movie), tracks, column="label")
    masks = sorted(src.glob("mask*.tif"))
    if masks and "ctc_label" in tracks.columns:
        return cell_outlines((io.read_labels(m) for m in masks), tracks)
    return None


def _export(args: argparse.Namespace) -> int:
    from segtopo._validate import InputError

    if not args.source.exists():
        raise InputError(f"{args.source}: no such file or folder; check the path")
    from segtopo._validate import check_not_input

    check_not_input([args.output], [args.source])
    if args.fmt == "ta":
        what = _ta(args)
    else:
        tracks, divisions, px, dt, shape, n_frames, name, frames = _tracks_source(args)
        if args.fmt == "geff":
            from segtopo.exchange.geff import write_geff

            write_geff(args.output, tracks, divisions, pixel_size=px, frame_interval=dt)
            what = f"a GEFF graph ({len(tracks)} nodes)"
        elif args.fmt == "trackmate":
            from segtopo.exchange.trackmate import cell_outlines, write_trackmate

            outlines = _outlines(args.source, tracks, frames, cell_outlines)
            write_trackmate(args.output, tracks, pixel_size=px, frame_interval=dt, shape=shape,
                            n_frames=n_frames, image_name=f"{name}.tif", outlines=outlines)
            what = (f"a TrackMate XML ({len(tracks)} spots"
                    f"{', with their outlines' if outlines is not None else ''})")
        else:
            what = _ctc(args.output, args.source, tracks, frames)
        units = (f"pixel size {px:g} um" if px else "no pixel size (pixel units)") + ", " + (
            f"frame interval {dt:g} s" if dt else "no frame interval (frame units)")
        what += f"; {units}"
    print(f"{args.source}: wrote {what} to {args.output}", file=sys.stdout)
    return 0
