"""``segtopo run``: a scene file (or one image / stack / folder) -> a batch of outputs."""

from __future__ import annotations

import argparse
import sys

from segtopo._validate import InputError

_DESCRIPTION = """\
Run a batch. SOURCE is either a scene file (TOML, see pipelines/README.md) or one input:
a raw membrane image, a raw (T, Y, X) stack, or a folder of raw frames. The stages that
run are decided from what the inputs are and what the scene asks (segmentation only for
raw images, tracking / sigma_n / T1 only for time-lapses, models only with a [models]
section); they are printed before the run starts.

Outputs in OUTDIR: one folder per stack (labels.tif, cells.csv, cedh.csv, figures, and
tracks.csv, divisions.csv, sigma.csv, sigma_fit.json, t1.csv, a_n.csv, CTC files for
time-lapses; for a single input given directly they go straight into OUTDIR), pooled
tables in OUTDIR/summary/, OUTDIR/manifest.json and OUTDIR/report.html.

Re-running with the same OUTDIR reuses finished work (content-hash cache); a changed
parameter redoes only the stages it affects. Exit code 0 when every stack succeeded,
1 when some failed (see the manifest), 2 for bad input.
"""


def register(sub) -> None:
    """Add the ``run`` subcommand."""
    p = sub.add_parser(
        "run",
        help="run a scene file (or one image, stack or folder) as a cached batch",
        description=_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("source", metavar="SCENE_OR_PATH",
                   help="scene file (.toml), or a raw image / stack / OME-Zarr store / folder "
                        "of frames")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: the cores available)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="dask.distributed scheduler address (e.g. tcp://host:8786); needs "
                        "the 'dask' extra and a file system shared with the workers")
    p.add_argument("--labels-format", default="tiff", choices=("tiff", "zarr"),
                   help="labels as labels.tif (default) or as an OME-Zarr label image "
                        "labels.ome.zarr (napari opens it beside an OME-Zarr movie)")
    p.add_argument("--dry-run", action="store_true",
                   help="print the stacks and stages that would run, then stop")
    p.add_argument("--quiet", action="store_true", help="no plan, progress or summary output")
    g = p.add_argument_group("for a single input given directly (not with a scene file)")
    g.add_argument("--kind", default="auto",
                   choices=("auto", "raw", "labels", "tissue_analyzer", "ctc"),
                   help="what the input is (default: auto-detected from the names)")
    g.add_argument("--axes", default=None, help="axes override, e.g. TYX")
    g.add_argument("--pixel-size", type=float, default=None, metavar="UM",
                   help="microns per pixel")
    g.add_argument("--frame-interval", type=float, default=None, metavar="S",
                   help="seconds between frames")
    g.add_argument("--cell-diameter", type=float, default=None, metavar="PIXELS",
                   help="expected cell diameter for segmentation (default: estimated)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from segtopo import pipeline

    src = args.source
    workers = pipeline.available_workers() if args.workers is None else args.workers
    if args.scheduler is None and not args.dry_run and workers > 1:
        pipeline.start_workers()  # the workers' imports run while the scene is read
    is_scene = src.lower().endswith(".toml")
    direct = {"--kind": args.kind != "auto", "--axes": args.axes is not None,
              "--pixel-size": args.pixel_size is not None,
              "--frame-interval": args.frame_interval is not None,
              "--cell-diameter": args.cell_diameter is not None}
    if is_scene:
        used = [k for k, v in direct.items() if v]
        if used:
            raise InputError(f"{used[0]} only applies to a single input given directly; with a "
                             f"scene file, set it in {src} instead (see pipelines/README.md)")
        scene = pipeline.load_scene(src)
    else:
        seg = {} if args.cell_diameter is None else {"cell_diameter": args.cell_diameter}
        scene = pipeline.implicit_scene(src, kind=args.kind, axes=args.axes,
                                        pixel_size=args.pixel_size,
                                        frame_interval=args.frame_interval, segment=seg)
    if args.workers is not None and args.scheduler:
        raise InputError("give either --workers (local processes) or --scheduler (a dask "
                         "cluster), not both")
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    plan = pipeline.plan_batch(scene)
    if args.dry_run:
        print(pipeline.describe_plan(plan, workers=workers, scheduler=args.scheduler))
        return 0
    log = None if args.quiet else (lambda text: print(text, flush=True))
    result = pipeline.run_batch(plan, args.output, workers=args.workers,
                                scheduler=args.scheduler,
                                progress=not args.quiet, log=log,
                                labels_format=args.labels_format)
    if result.failed and args.quiet:
        for name in result.failed:
            err = result.manifest["stacks"].get(name, {}).get("error")
            print(f"segtopo run: stack {name} failed: {err}", file=sys.stderr)
    return result.exit_code
