"""Planning: the stacks of a scene (:class:`Stack`) and the stages each one needs."""

from __future__ import annotations

import dataclasses
import glob as _glob
import os
import re
from pathlib import Path

from segtopo._validate import InputError
from segtopo.pipeline.scene import _GLOB_CHARS, InputSpec, Scene, _safe_name, _SceneText, load_scene
from segtopo.pipeline.stages import _PER_STACK, _TIMELAPSE_STAGES, stage_available


@dataclasses.dataclass(frozen=True)
class Stack:
    """One stack of a batch, resolved from an input.

    Attributes
    ----------
    name : str
        Unique in the batch; also its output folder.
    kind : str
        ``raw``, ``labels`` or ``tissue_analyzer``.
    sources : tuple of str
        The files read, in frame order (one stack file, frame files, or a skeleton).
    n_frames : int
    shape : (int, int)
        (Y, X) of a frame.
    axes, projection, channel, pixel_size, frame_interval
        As in :class:`InputSpec` (metadata filled in).
    correction, mask : str or None
        Auxiliary files of the stack.
    lineage : str or None
        The track file (``res_track.txt`` / ``man_track.txt``) of a Cell Tracking
        Challenge input: the track stage reads this lineage instead of tracking.
    """

    name: str
    kind: str
    sources: tuple
    n_frames: int
    shape: tuple
    axes: str | None = None
    projection: str = "max"
    channel: int = 0
    pixel_size: float | None = None
    frame_interval: float | None = None
    correction: str | None = None
    mask: str | None = None
    dtype: str = ""
    image: str | None = None
    lineage: str | None = None


def _natural(s: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", s)]


_LABEL_NAME = re.compile(
    r"(_masks?$|_seg$|^mask\d*$|^man_(seg|track)\d*$|_labels?$|^labels?$)", re.I)


def _stem(p: Path) -> str:
    name = p.name
    for suf in (".ome.tiff", ".ome.tif", ".tiff", ".tif", ".png", ".npy", ".ome.zarr", ".zarr"):
        if name.lower().endswith(suf):
            return name[: -len(suf)]
    return p.stem


def _auto_kind(p: Path) -> str:
    from segtopo import io, ngff

    if ngff.is_zarr(p):  # an OME-Zarr label image says so in its metadata
        return "labels" if ngff._Image(p).is_label or _LABEL_NAME.search(_stem(p)) else "raw"
    if p.is_dir():
        if io.find_tissue_analyzer(p):
            return "tissue_analyzer"
        from segtopo.lineage import is_ctc_folder

        if is_ctc_folder(p):
            return "ctc"
        files = [f for f in p.iterdir() if f.suffix.lower() in io.IMAGE_SUFFIXES]
        if files and all(_LABEL_NAME.search(_stem(f)) for f in files):
            return "labels"
    elif _LABEL_NAME.search(_stem(p)):
        return "labels"
    from segtopo._kind import detect_kind  # the names do not say: ask the pixels

    return "labels" if detect_kind(p).kind == "labels" else "raw"




def _aux_path(template: str | None, root: Path, stem: str, name: str, what: str,
              where: str) -> str | None:
    if template is None:
        return None
    has_placeholder = "{stem}" in template or "{name}" in template
    try:
        rel = template.format(stem=stem, name=name)
    except (KeyError, IndexError, ValueError):
        raise InputError(f"{where}: {what} = {template!r} has an unknown placeholder; only "
                         "{stem} and {name} are replaced") from None
    p = Path(rel) if Path(rel).is_absolute() else root / rel
    if p.is_file():
        return os.fspath(p)
    if has_placeholder:
        return None  # this stack has none
    raise InputError(f"{where}: {what} file {p} does not exist; check the path (relative to "
                     f"{root})")


def _resolve_input(spec: InputSpec, index: int, scene: Scene) -> list[Stack]:
    from segtopo import io, ngff

    st = _SceneText(scene.source, scene.text)
    where = st.where("inputs", "path", index)
    pattern = spec.path
    full = pattern if Path(pattern).is_absolute() else os.fspath(scene.root / pattern)
    if _GLOB_CHARS.search(pattern):
        matches = sorted((Path(m) for m in _glob.glob(full, recursive=True)),
                         key=lambda q: _natural(os.fspath(q)))
        matches = [m for m in matches if m.is_dir() or m.suffix.lower() in io.IMAGE_SUFFIXES]
        if not matches:
            raise InputError(f"{where} = {pattern!r}: the glob matches no image file or folder "
                             f"(looked in {scene.root}); fix the pattern")
    else:
        p = Path(full)
        if not p.exists():
            raise InputError(f"{where} = {pattern!r}: {p} does not exist; check the path "
                             f"(relative paths start at {scene.root})")
        matches = [p]
    stacks = []
    for m in matches:
        kind = _auto_kind(m) if spec.kind == "auto" else spec.kind
        prefix = f"{spec.name}-" if spec.name else ""
        if kind == "tissue_analyzer":
            names = io.find_tissue_analyzer(m) if m.is_dir() else []
            if not names:
                raise InputError(f"{where}: {m} is not a Tissue Analyzer folder (no "
                                 "<image>/handCorrection.tif inside); check kind or the path")
            for n in names:
                folder = m if n == "." else m / n
                f = next(folder / x for x in ("handCorrection.tif", "handCorrection.png")
                         if (folder / x).is_file())
                info = io.image_info(f)
                stem = folder.name
                beside = [folder.parent / f"{stem}{x}" for x in (".tif", ".tiff", ".png")]
                image = next((os.fspath(b) for b in beside if b.is_file()), None)
                stacks.append(Stack(
                    image=image,
                    name=_safe_name(prefix + stem), kind="tissue_analyzer",
                    sources=(os.fspath(f),), n_frames=1,
                    shape=(info.shape[info.axes.index("Y")], info.shape[info.axes.index("X")]),
                    pixel_size=spec.pixel_size, frame_interval=spec.frame_interval,
                    mask=_aux_path(spec.mask, scene.root, stem, prefix + stem, "mask", where),
                    dtype=str(info.dtype),
                ))
            continue
        lineage_file = None
        if ngff.is_zarr(m):  # an OME-Zarr store: one stack, frames read lazily
            if kind not in ("raw", "labels"):
                raise InputError(f"{where}: {m} is an OME-Zarr store; it can be kind = "
                                 f"\"raw\" or \"labels\", not {kind!r}")
            files = [m]
            infos = [ngff.image_info(m, axes=spec.axes)]
            stem = _stem(m)
        elif kind == "ctc":
            from segtopo import lineage

            if not m.is_dir():
                raise InputError(f"{where}: {m} is not a folder; kind = \"ctc\" needs a Cell "
                                 "Tracking Challenge folder (res_track.txt or man_track.txt "
                                 "with its masks)")
            track_file = lineage._find_ctc(m)[1]  # (the lineage is validated when read)
            files = lineage.ctc_mask_files(m)
            infos = [io.image_info(f, axes=spec.axes) for f in files]
            stem = m.name
            lineage_file = os.fspath(track_file)
            kind = "labels"
        elif m.is_dir():
            files = io.list_frame_files(m)
            infos = [io.image_info(f, axes=spec.axes) for f in files]
            multi = [f for f, inf in zip(files, infos, strict=False) if inf.n_frames > 1]
            if multi and len(files) > 1:
                raise InputError(
                    f"{where}: folder {m} holds multi-frame stacks ({multi[0].name}); a folder is "
                    "read as one time-lapse of single frames: use a glob such as "
                    f"path = \"{pattern.rstrip('/')}/*.tif\" to make each file a stack"
                )
            stem = m.name
        else:
            files = [m]
            infos = [io.image_info(m, axes=spec.axes)]
            stem = _stem(m)
        info = infos[0]
        shape = (info.shape[info.axes.index("Y")], info.shape[info.axes.index("X")])
        for f, inf in zip(files[1:], infos[1:], strict=False):
            s2 = (inf.shape[inf.axes.index("Y")], inf.shape[inf.axes.index("X")])
            if s2 != shape:
                raise InputError(f"{f}: frame of shape {s2} differs from {files[0].name} "
                                 f"{shape}; all frames of a time-lapse must have one shape")
        name = prefix + stem
        stacks.append(Stack(
            name=_safe_name(name), kind=kind, sources=tuple(os.fspath(f) for f in files),
            n_frames=int(sum(inf.n_frames for inf in infos)), shape=tuple(int(s) for s in shape),
            axes=spec.axes, projection=spec.projection, channel=spec.channel,
            pixel_size=spec.pixel_size if spec.pixel_size is not None else info.pixel_size,
            frame_interval=(spec.frame_interval if spec.frame_interval is not None
                            else info.frame_interval),
            correction=_aux_path(spec.correction, scene.root, stem, name, "correction", where),
            mask=_aux_path(spec.mask, scene.root, stem, name, "mask", where),
            dtype=str(info.dtype), lineage=lineage_file,
        ))
    if spec.name and len(stacks) == 1 and not _GLOB_CHARS.search(pattern):
        stacks = [dataclasses.replace(stacks[0], name=_safe_name(spec.name))]
    for key in ("correction", "mask"):
        tmpl = getattr(spec, key)
        if tmpl and stacks and all(getattr(s, key) is None for s in stacks):
            raise InputError(f"{st.where('inputs', key, index)} = {tmpl!r}: no stack has such "
                             "a file; check the path and the {stem} placeholder")
    return stacks


@dataclasses.dataclass
class Plan:
    """Which stages run on which stacks, and why others are skipped.

    Attributes
    ----------
    scene : Scene
    stacks : list of Stack
        Sorted by name.
    stages : dict of str -> list of str
        Stack name -> its stages in order.
    batch_stages : list of str
        Stages run once for the batch (``pool``, ``models``, ``simulate``).
    skipped : list of (str, str)
        (stage, reason) of what does not run.
    flat : bool
        Outputs of the single stack go straight into OUTDIR (``segtopo run PATH``).
    """

    scene: Scene
    stacks: list
    stages: dict
    batch_stages: list
    skipped: list
    flat: bool = False


def plan_batch(scene) -> Plan:
    """Resolve the inputs of a scene into stacks and decide the stages of each.

    Parameters
    ----------
    scene : Scene or str or Path
        A scene, or the path of a scene file.

    Returns
    -------
    Plan
    """
    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    stacks = []
    for i, spec in enumerate(scene.inputs):
        stacks.extend(_resolve_input(spec, i, scene))
    seen = {}
    for s in stacks:
        if s.name in seen:
            raise InputError(
                f"{scene.source or 'scene'}: two stacks are both named {s.name!r} "
                f"({seen[s.name]} and {s.sources[0]}); give their [[inputs]] distinct "
                "name = \"...\" prefixes"
            )
        seen[s.name] = s.sources[0]
    stacks.sort(key=lambda s: _natural(s.name))
    skipped = [(stage, f"section ignored: {reason}") for stage, reason in scene.ignored]
    avail = {st: stage_available(st) for st in _PER_STACK if st != "labels"}
    avail["labels"] = None
    stages = {}
    single = [s.name for s in stacks if s.n_frames < 2]
    for s in stacks:
        lst = ["segment" if s.kind == "raw" else "labels", "topology", "cedh"]
        if s.n_frames >= 2:
            lst += list(_TIMELAPSE_STAGES)
        lst.append("figures")
        lst = [x for x in lst if x not in scene.skip and not avail.get(x)]
        if "track" not in lst:
            lst = [x for x in lst if x not in ("sigma", "a_n")]
        stages[s.name] = lst
    raw = [s.name for s in stacks if s.kind == "raw"]
    if stacks and not raw:
        skipped.append(("segment", "every input is already labelled"))
    elif raw and len(raw) < len(stacks):
        skipped.append(("segment", f"{len(stacks) - len(raw)} labelled stack(s) are read as "
                                   "they are"))
    for st in ("track", "sigma", "a_n", "figures", "segment"):
        if st in scene.skip:
            skipped.append((st, "[scene] skip lists it"))
        elif avail.get(st) and (st != "segment" or raw) and (
                st == "figures" or any(s.n_frames >= 2 for s in stacks)):
            skipped.append((st, f"not available: {avail[st]}"))
    if stacks and single and "track" not in scene.skip and not avail.get("track"):
        what = "every stack is a single image" if len(single) == len(stacks) else \
            f"{len(single)} stack(s) are single images"
        skipped.append(("track, sigma, a_n", f"{what} (time-lapse stages need >= 2 frames)"))
    batch = ["pool"] if stacks else []
    if scene.models is not None and "models" not in scene.skip:
        batch.append("models")
    else:
        skipped.append(("models", "[scene] skip lists it" if "models" in scene.skip
                        else "no [models] section"))
    if scene.simulate is not None and "simulate" not in scene.skip:
        batch.append("simulate")
    elif scene.simulate is not None:
        skipped.append(("simulate", "[scene] skip lists it"))
    elif not any(st == "simulate" for st, _ in scene.ignored):
        skipped.append(("simulate", "no [simulate] section"))
    if not stacks:
        skipped.append(("per-stack stages", "the scene has no image inputs"))
    return Plan(scene=scene, stacks=stacks, stages=stages, batch_stages=batch, skipped=skipped,
                flat=scene.source is None and len(stacks) == 1)


def frame_parallel(n_stacks: int, workers: int, scheduler: str | None) -> bool:
    """Whether the frames of each stack, rather than the stacks, are spread over the workers.

    So when there are fewer stacks than local workers (one long movie on every core), or a
    single stack on a dask cluster.
    """
    if scheduler:
        return n_stacks == 1
    return workers > 1 and 0 < n_stacks < workers


def describe_split(plan: Plan, *, workers: int = 1, scheduler: str | None = None) -> str:
    """How the work of a run is split over the workers (a few lines of text)."""
    from segtopo.pipeline import frames as F

    n = len(plan.stacks)
    where = f"the dask cluster at {scheduler}" if scheduler else f"{workers} local workers"
    if not n:
        return "how the work is split: no stack to run"
    if not frame_parallel(n, workers, scheduler):
        if workers <= 1 and not scheduler:
            return ("how the work is split: everything in this process, stack by stack, "
                    "frame by frame")
        return (f"how the work is split: {n} stacks over {where}, one stack per worker at a "
                "time (its frames in order, streamed); pooled tables and the report here")
    frames = sum(s.n_frames for s in plan.stacks)
    lines = [f"how the work is split: the frames of {'each' if n > 1 else 'the'} stack "
             f"({frames} frame{'s' if frames != 1 else ''}) over {where}:"]
    segmented = [s for s in plan.stacks if plan.stages[s.name][0] == "segment"]
    movies = any(s.n_frames > 1 for s in segmented)
    if movies:
        win = _frames(F.CLUSTER_WINDOW if scheduler else F.WINDOW, "windows")
        lines.append(f"  segment   in {win} on the workers (with the drift between their "
                     "frames); the temporal pass (mitotic daughters) here, in frame order "
                     "(sequential: its state reaches back over all frames); a stack with "
                     "one correction mask per frame in one window (its marks carry forward)")
    if any(s.n_frames == 1 for s in segmented):
        lines.append("  segment   a single image on a worker, as 'segtopo segment' segments it; "
                     "its vertex decisions are kept with the labels for its cell table")
    chunks = _frames(F.CLUSTER_WINDOW if scheduler else F.TABLE_CHUNK, "chunks")
    lines.append(f"  topology  cell tables in {chunks} on the workers "
                 "(with tracking's first step, measuring each frame), written here in frame "
                 "order")
    rest = [st for st in ("cedh", "track", "sigma", "a_n")
            if any(st in plan.stages[s.name] for s in plan.stacks)]
    if any("figures" in plan.stages[s.name] for s in plan.stacks):
        lines.append("  figures   the overlay and the time-lapse animation's pictures, one part "
                     "per worker, drawn on the workers (while sigma_n, a_n and the CEDH "
                     "are made here) and written here")
    if rest:
        lines.append(f"  {', '.join(rest)} here, sequential (cheap beside segmentation; "
                     "tracking links frame t to t+1 in order)")
    if movies or not segmented:
        lines.append("  pipelined: the labels go frame by frame to the cell tables and "
                     "tracking as the temporal pass makes them, while the workers segment "
                     "later frames")
    lines.append(f"  at most {F.IN_FLIGHT} tasks in flight per worker and {F.QUEUE} frames "
                 "queued per stage: memory does not grow with the number of frames")
    return "\n".join(lines)


def _frames(n: int, what: str) -> str:
    """``windows of 1 frame``, ``chunks of 2 frames``."""
    return f"{what} of {n} frame{'s' if n != 1 else ''}"


def describe_plan(plan: Plan, *, workers: int | None = None,
                  scheduler: str | None = None) -> str:
    """Return the plan as text: the stacks, the stages that run and those skipped, and why.

    With ``workers`` or ``scheduler``, also how the work is split (:func:`describe_split`).
    """
    n_t = sum(s.n_frames >= 2 for s in plan.stacks)
    lines = [f"scene {plan.scene.name!r}: {len(plan.stacks)} stack(s) "
             f"({n_t} time-lapse, {len(plan.stacks) - n_t} single image)"]
    counts: dict[str, list] = {}
    for s in plan.stacks:
        for st in plan.stages[s.name]:
            counts.setdefault(st, []).append(s)
    why = {
        "segment": "raw membrane images",
        "labels": "already labelled (read as they are)",
        "topology": "every stack",
        "cedh": "every stack",
        "track": "time-lapses (>= 2 frames)",
        "sigma": "time-lapses",
        "a_n": "time-lapses",
        "figures": "every stack",
    }
    lines.append("runs:")
    for st in _PER_STACK:
        if st in counts:
            lines.append(f"  {st:<9} on {len(counts[st])} stack(s): {why[st]}")
    for st in plan.batch_stages:
        reason = {"pool": "pooled tables over the batch",
                  "models": "the scene has a [models] section",
                  "simulate": f"{len(plan.scene.simulate or [])} vertex simulation(s) "
                              "of the [simulate] section"}[st]
        lines.append(f"  {st:<9} once: {reason}")
    if plan.skipped:
        lines.append("skipped:")
        for st, reason in plan.skipped:
            lines.append(f"  {st:<9} {reason}")
    if workers is not None or scheduler:
        lines.append(describe_split(plan, workers=workers or 1, scheduler=scheduler))
    return "\n".join(lines)
