"""``segtopo track``: label time-lapse -> tracks, divisions, sigma_n, T1 events, a_n, CTC."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from segtopo.cli._inputs import add_kind_option


def register(sub) -> None:
    """Add the ``track`` subcommand."""
    p = sub.add_parser(
        "track",
        help="label time-lapse -> tracks, divisions, sigma_n, T1, a_n (CTC lineage)",
        description="Track the cells of a segmented time-lapse (a folder of per-frame label "
        "images sorted by name, or a (T, Y, X) label stack) and write into OUTDIR: the Cell "
        "Tracking Challenge lineage (maskTTT.tif, res_track.txt), tracks.csv, divisions.csv, "
        "sigma.csv, sigma_fit.json, t1.csv, a_n.csv, drift.csv and the figures sigma.png and "
        "a_n.png. Daughters of a division get new track ids whose parent is the mother "
        "(CTC convention). A Cell Tracking Challenge folder (res_track.txt or man_track.txt "
        "with its masks) is read as a lineage, not re-tracked, unless --retrack.",
    )
    p.add_argument("labels", type=Path, metavar="LABELS",
                   help="folder of label frames, or a (T, Y, X) label stack")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="OUTDIR",
                   help="output folder (created)")
    p.add_argument("--background", type=int, default=None, metavar="N",
                   help="label of the outside region besides 0 (e.g. 1); not a cell. Default: "
                   "a label much bigger than a cell running along the image edge is found in "
                   "each frame and treated as outside (--background 0: every label is a cell)")
    p.add_argument("--frame-interval", type=float, default=None, metavar="S",
                   help="seconds per frame (default: from the file's metadata, if any); "
                   "adds per-hour rates to sigma.csv")
    p.add_argument("--min-contact", type=int, default=1, metavar="PX",
                   help="pixel contacts needed for two cells to be neighbours (default 1)")
    p.add_argument("--persistence", type=int, default=2, metavar="K",
                   help="frames a neighbour change must persist to count as a T1 event "
                   "(default 2; 1 counts every change)")
    p.add_argument("--lookback", default="1", metavar="L",
                   help="frames before a division at which the mother's class is taken "
                   "(default 1 = the last frame before the division), or 'auto': her "
                   "last frame before her mitotic rounding began")
    p.add_argument("--min-iou", type=float, default=0.25,
                   help="smallest overlap (IoU) of two cells that may be linked (default 0.25)")
    p.add_argument("--no-drift", action="store_true",
                   help="do not compensate the global movement of the tissue between frames")
    p.add_argument("--axes", default=None, help="axes of a label stack, e.g. TYX")
    p.add_argument("--retrack", action="store_true",
                   help="track the masks of a CTC folder again instead of reading its lineage")
    p.add_argument("--parquet", action="store_true",
                   help="also write tracks.parquet and divisions.parquet")
    p.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    add_kind_option(p, "'labels' reads it as labels whatever it looks like")
    p.set_defaults(func=_track)


def _track(args: argparse.Namespace) -> int:
    from segtopo import io
    from segtopo._progress import progress
    from segtopo._validate import InputError, check_positive
    from segtopo.cli import _inputs
    from segtopo.track import track_labels_to_dir

    cmd = "track"
    path = args.labels
    _inputs.check_outputs(cmd, [args.output], [path])
    if not path.exists():
        raise InputError(f"{path}: no such file or folder; check the path")
    frame_interval = args.frame_interval
    if frame_interval is not None:
        frame_interval = check_positive(frame_interval, name="--frame-interval")
    if args.lookback != "auto":
        given = args.lookback
        args.lookback = int(given) if given.strip().isdigit() else 0
        if args.lookback < 1:
            raise InputError(f"--lookback must be >= 1 frame or 'auto', got {given!r}")
    from segtopo import lineage

    if not args.retrack and lineage.is_ctc_folder(path):
        from segtopo.track import lineage_to_dir

        n = len(lineage.ctc_mask_files(path))
        if n < 2:
            raise InputError(f"{path}: this CTC lineage holds {n} frame; the time-lapse "
                             "stages (divisions, sigma_n, T1) need >= 2 frames")
        res = lineage_to_dir(
            path, args.output, frame_interval=frame_interval, lookback=args.lookback,
            background=args.background or 0, min_contact=args.min_contact,
            persistence=args.persistence, figures=not args.no_figures, parquet=args.parquet)
        return _summary(args, path, res)
    n_frames = None
    if path.is_dir():
        if not io.find_tissue_analyzer(path):
            n_frames = len(io.list_frame_files(path))
    else:
        info = io.image_info(path, axes=args.axes)
        _inputs.describe_read(info, cmd)
        n_frames = info.n_frames
        if frame_interval is None:
            frame_interval = info.frame_interval
    guess = _inputs.check_frame_kind(path, ("labels", "membrane"), command=cmd, kind=args.kind,
                                     axes=args.axes)
    if guess.kind == "membrane":
        raise _inputs.membrane_error(path, guess, cmd)
    if n_frames is not None and n_frames < 2:
        raise InputError(
            f"{path}: holds {n_frames} frame; the time-lapse stages (tracking, divisions, "
            "sigma_n, T1) need >= 2 frames: give a label stack or a folder of frames"
        )
    frames = io.iter_label_frames(path, axes=args.axes, background=args.background or 0)
    frames = _inputs.without_outside(frames, background=args.background, path=path, command=cmd)
    frames = _inputs.noting_empty(frames, background=_inputs.background_for(args.background),
                                  path=path, command=cmd)
    frames = progress(frames, total=n_frames, label=cmd)
    res = track_labels_to_dir(
        frames, args.output, n_frames=n_frames, frame_interval=frame_interval,
        lookback=args.lookback, background=_inputs.background_for(args.background),
        min_contact=args.min_contact,
        persistence=args.persistence, min_iou=args.min_iou, drift=not args.no_drift,
        figures=not args.no_figures, parquet=args.parquet,
    )
    return _summary(args, path, res)


def _summary(args: argparse.Namespace, path: Path, res) -> int:
    import json

    n_tracks = res.tracks["track_id"].nunique()
    with open(Path(args.output) / "sigma_fit.json") as fh:  # the fit the folder holds
        fit = json.load(fh)
    lam = (f"lambda = {fit['lambda']:.3f} +- {fit['lambda_se']:.3f}" if fit["success"]
           else "lambda not estimated")
    confirmed = (f" ({int(res.divisions['confirmed'].sum())} confirmed)"
                 if "confirmed" in res.divisions.columns else "")
    print(
        f"{path}: {res.tracks['frame'].nunique()} frames, {n_tracks} tracks, "
        f"{len(res.divisions)} divisions{confirmed}, "
        f"{len(res.t1)} T1 edge changes; {lam}; "
        f"wrote {args.output}",
        file=sys.stdout,
    )
    if not fit["success"]:
        print(f"segtopo track: warning: lambda not estimated: {fit['message']}", file=sys.stderr)
    return 0
