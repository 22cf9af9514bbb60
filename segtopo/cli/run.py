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
                   help="what the input is (default: detected from the folder layout and the "
                   "pixels: raw intensities are segmented, label images measured)")
    g.add_argument("--background", type=int, default=None, metavar="N",
                   help="label of the outside region of a label input besides 0 (default: "
                   "found when a label much bigger than a cell runs along the image edge)")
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
    from segtopo._progress import interactive

    src = args.source
    workers = pipeline.available_workers() if args.workers is None else args.workers
    is_scene = src.lower().endswith(".toml")
    if args.scheduler is None and not args.dry_run and workers > 1:
        # the workers' imports run while the scene is read; one movie (a file or a store,
        # not a scene or a folder of stacks) runs frame-parallel: its workers import less
        import os

        from segtopo.ngff import is_zarr

        one = not is_scene and (os.path.isfile(src) or is_zarr(src))
        pipeline.start_workers(frames=one)
    direct = {"--kind": args.kind != "auto", "--axes": args.axes is not None,
              "--pixel-size": args.pixel_size is not None,
              "--frame-interval": args.frame_interval is not None,
              "--cell-diameter": args.cell_diameter is not None,
              "--background": args.background is not None}
    if is_scene:
        used = [k for k, v in direct.items() if v]
        if used:
            raise InputError(f"{used[0]} only applies to a single input given directly; with a "
                             f"scene file, set it in {src} instead (see pipelines/README.md)")
        scene = pipeline.load_scene(src)
    else:
        seg = {} if args.cell_diameter is None else {"cell_diameter": args.cell_diameter}
        from segtopo._validate import check_not_input

        check_not_input([args.output], [src])
        kind, background, notes = _direct_kind(args)
        topo = {} if not background else {"background": background}
        scene = pipeline.implicit_scene(src, kind=kind, axes=args.axes,
                                        pixel_size=args.pixel_size,
                                        frame_interval=args.frame_interval, segment=seg,
                                        topology=topo)
    if args.workers is not None and args.scheduler:
        raise InputError("give either --workers (local processes) or --scheduler (a dask "
                         "cluster), not both")
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    plan = pipeline.plan_batch(scene)
    _check_outputs(args, plan)
    _check_outside(plan, scene, None if is_scene else args.source)
    for text in [] if is_scene else notes:  # said once every check has passed
        print(f"segtopo run: note: {text}", file=sys.stderr)
    if args.dry_run:
        print(pipeline.describe_plan(plan, workers=workers, scheduler=args.scheduler))
        return 0
    log = None if args.quiet else (lambda text: print(text, flush=True))
    result = pipeline.run_batch(plan, args.output, workers=args.workers,
                                scheduler=args.scheduler,
                                progress=False if args.quiet else interactive(), log=log,
                                labels_format=args.labels_format)
    if result.failed and args.quiet:
        for name in result.failed:
            err = result.manifest["stacks"].get(name, {}).get("error")
            print(f"segtopo run: stack {name} failed: {err}", file=sys.stderr)
    return result.exit_code


def _direct_kind(args) -> tuple[str, int | None, list]:
    """Kind and background label of an input given directly, and notes to print.

    The kind comes from the pixels when ``--kind auto``.
    """
    import os

    from segtopo import _kind, io
    from segtopo.cli import _inputs

    src, kind, background = args.source, args.kind, args.background
    notes = []
    if not os.path.exists(src):
        raise InputError(f"{src}: no such file or folder; check the path")
    if os.path.isdir(src):
        from segtopo.lineage import is_ctc_folder

        if io.find_tissue_analyzer(src) or is_ctc_folder(src):
            return kind, background, notes
    if os.path.isfile(src):
        notes += _inputs.read_notes(io.image_info(src, axes=args.axes))
    if kind == "auto":
        g = _kind.detect_kind(src, axes=args.axes)
        if g.kind == "membrane":
            if g.thin:
                raise _inputs.membrane_error(src, g, "run")
            raise InputError(
                f"{src}: looks like {g.why}; segment it with 'segtopo segment {src} -o "
                f"labels.tif' (which reads the mask's polarity), then 'segtopo run labels.tif "
                f"-o {args.output}' (or --kind raw to segment it as an image)")
        kind = "labels" if g.kind == "labels" else "raw"
        if kind == "labels":
            notes.append(f"{src}: looks like {g.why}: measured as labels, not segmented "
                         "(--kind raw to segment it)")
    if kind == "labels" and background is None:
        first = next(io.iter_label_frames(src, axes=args.axes))
        found = _kind.outside_labels(first)
        if len(found) > 1:
            raise InputError(
                f"{src}: frame 0 has {len(found)} labels that look like the outside of the "
                f"tissue ({', '.join(str(v) for v, _ in found)}); give --background N for the "
                "one that is, or measure it with 'segtopo measure' / 'segtopo track', which "
                "treat every such label as outside")
        if found:
            background = found[0][0]
            notes.append(f"{src}: label {background} ({found[0][1]}) looks like the outside of "
                         f"the tissue: treated as background (--background {background}); "
                         "--background 0 counts it as a cell")
    return kind, background, notes


def _check_outputs(args, plan) -> None:
    """Refuse an output folder that is, or holds, one of the inputs."""
    from segtopo._validate import check_not_input

    inputs = [args.source]
    for st in plan.stacks:
        inputs += [*st.sources, st.correction, st.mask, st.image, st.lineage]
    check_not_input([args.output], inputs)


def _check_outside(plan, scene, direct) -> None:
    """Stop when a label stack has an outside region the run would count as a cell.

    The run's topology stage takes one background label for every frame; ``measure`` and
    ``track`` instead find the outside in each frame, so they are named as the fix when
    the outside changes label from frame to frame.
    """
    from segtopo import _kind, io

    topo = scene.params.get("topology")
    background = int(getattr(topo, "background", 0) or 0)
    for st in plan.stacks:
        if st.kind != "labels" or st.lineage:
            continue
        t = 0
        for src in st.sources:
            for lab in io.iter_label_frames(src, axes=st.axes):
                found = _kind.outside_labels(lab, background=background)
                if found:
                    v, text = found[0]
                    where = (f"give --background {v}" if direct and not background and t == 0
                             else f"set [topology] background = {v} in {scene.source}"
                             if not direct and not background and t == 0 else
                             "the outside changes label from frame to frame: measure or "
                             "track it with 'segtopo measure' / 'segtopo track', which find "
                             "it in every frame")
                    raise InputError(f"{src}: frame {t}: label {v} ({text}) looks like the "
                                     f"outside of the tissue, not a cell; {where}")
                t += 1
