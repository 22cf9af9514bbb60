"""Batch runs: a scene file -> the stages the scene needs -> cached, resumable outputs.

A *scene* (TOML, documented in ``pipelines/README.md``) names the inputs of a batch
(globs of image stacks, folders of frames, label images, Tissue Analyzer folders) and the
parameters of each stage. The parameters of a stage are the keyword arguments of the
stage function itself (``[segment]`` = :func:`segtopo.segment.segment`, ``[topology]`` =
:func:`segtopo.topology.cell_table`, ``[cedh]`` = :func:`segtopo.stats.cedh`, ...): one
frozen dataclass per stage is built from the function's signature (:func:`stage_params`),
so a TOML key is a keyword argument, and an unknown key is an error that lists the valid
ones.

Stages of one stack (each writes into ``OUTDIR/<stack>/``):

========== ===================================== ==========================================
stage      runs when                             writes
========== ===================================== ==========================================
segment    the input is a raw membrane image     ``labels.tif``
labels     the input is already labelled         ``labels.tif`` (a copy, one page a frame)
topology   always                                ``cells.csv``
cedh       always                                ``cedh.csv``
track      >= 2 frames (and segtopo.track)       the files of ``segtopo track``
sigma      >= 2 frames                           ``sigma.csv``, ``sigma_fit.json``
a_n        >= 2 frames                           ``a_n.csv``
figures    always (and segtopo.figures)          ``overlay.png``, ``cedh.png``, ...
========== ===================================== ==========================================

Then, once for the batch, in ``OUTDIR/summary/``: pooled tables (``pool``), model
steady states and their comparison with the pooled CEDH (``models``, only with a
``[models]`` section), vertex simulations (``simulate``, only with a ``[simulate]``
section), pooled figures; then ``OUTDIR/manifest.json`` and ``OUTDIR/report.html``.

Caching. Every stage of every stack has a content key: the SHA-256 of the stage name, its
resolved parameters, the segtopo version, the keys of the stages it reads from and, for
the first stage, the bytes of the input files. A finished stage writes its outputs
atomically (``segtopo._atomic``) and then a record ``.cache/<stage>.json`` with its key and
the SHA-256 of each output. A re-run skips a stage whose record matches its key and whose
outputs are intact, so a changed parameter redoes only that stage and the ones after it,
and a killed run loses only the work in progress (the temporary files it leaves are
removed by the next run).

Parallelism. Stacks are independent jobs: local processes by default
(:class:`concurrent.futures.ProcessPoolExecutor`, one worker per available core), or a
dask.distributed scheduler (``scheduler="tcp://host:8786"``; the workers must see the same
file system). Results do not depend on the scheduler or the number of workers: every
stack is computed by the same code in one process, pooled tables are assembled in the
main process from the files in sorted stack order, and no table holds a timestamp.
Stacks are streamed frame by frame: a worker holds a few frames at a time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob as _glob
import hashlib
import importlib
import inspect
import json
import math
import os
import re
import sys
import threading
import time
import tomllib
import types
import typing
import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import __version__
from segtopo import _columns as C
from segtopo._atomic import atomic_path, save_figure, write_csv, write_json
from segtopo._validate import InputError

__all__ = [
    "STAGES",
    "INPUT_KINDS",
    "StageInfo",
    "InputSpec",
    "Scene",
    "Stack",
    "Plan",
    "BatchResult",
    "stage_params",
    "stage_available",
    "load_scene",
    "implicit_scene",
    "plan_batch",
    "describe_plan",
    "run_batch",
    "available_workers",
    "start_workers",
]

INPUT_KINDS = ("auto", "raw", "labels", "tissue_analyzer", "ctc")
"""Values of ``kind`` in an ``[[inputs]]`` table."""

_TOP_KEYS = ("scene", "inputs")
_SCENE_KEYS = ("name", "description", "skip")
_CACHE = ".cache"
_SUMMARY = "summary"
_LOCK = ".segtopo.lock"
_WORKERS_LOCK = ".segtopo.workers.lock"
_GLOB_CHARS = re.compile(r"[*?\[]")


# ======================================================================================
# stages and their parameters
# ======================================================================================


@dataclasses.dataclass(frozen=True)
class StageInfo:
    """What a stage is: where its function lives and what it reads and writes.

    Attributes
    ----------
    name : str
        Stage name, also the TOML section of its parameters.
    module, function : str
        The stage function (its keyword arguments are the parameters).
    supplied : tuple of str
        Keyword arguments the pipeline fills in itself (arrays, per-stack metadata).
    needs : tuple of str
        Stages whose outputs it reads (``"labels"`` = segment or labels).
    description : str
    """

    name: str
    module: str
    function: str
    supplied: tuple = ()
    needs: tuple = ()
    description: str = ""
    batch: bool = False


def _figure_options(*, dpi: int = 120, frame: int = 0):
    """Options of the per-stack figures: PNG resolution and the frame of the overlay."""
    return dpi, frame


def _pool_options():
    """The pooled tables take the parameters of ``[cedh]``, ``[sigma]`` and ``[a_n]``."""


STAGES: dict[str, StageInfo] = {
    s.name: s
    for s in (
        StageInfo("segment", "segtopo.segment", "segment",
                  ("image", "seeds", "mask", "correction"), (),
                  "membrane images -> labels (seeded watershed)"),
        StageInfo("labels", "segtopo.io", "iter_label_frames", ("path", "axes", "background"),
                  (), "label images / Tissue Analyzer skeletons read as they are"),
        StageInfo("topology", "segtopo.topology", "cell_table",
                  ("labels", "mask", "pixel_size", "frame", "pairs"), ("labels",),
                  "labels -> cell table (neighbour counts, border flags)"),
        StageInfo("cedh", "segtopo.stats", "cedh", ("cells",), ("topology",),
                  "cell table -> CEDH with confidence intervals"),
        StageInfo("track", "segtopo.track", "track",
                  ("label_frames", "on_frame", "frame_ids", "pixel_size", "background",
                   "min_contact"),
                  ("labels",), "label frames -> tracks, divisions, T1 events, CTC lineage"),
        StageInfo("sigma", "segtopo.stats", "sigma_table",
                  ("tracks", "divisions", "frame_interval"), ("track",),
                  "tracks -> sigma_n and its exponential fit"),
        StageInfo("a_n", "segtopo.stats", "a_n_table", ("tracks", "t1"), ("track",),
                  "tracks + T1 events -> a_n^+ / a_n^-"),
        StageInfo("figures", "segtopo.pipeline", "_figure_options", (),
                  ("labels", "topology", "cedh", "sigma", "a_n"),
                  "polygon-class overlay, CEDH, sigma_n and a_n figures"),
        StageInfo("pool", "segtopo.pipeline", "_pool_options", (), (),
                  "pooled CEDH, sigma_n (+ fit) and a_n over the batch", batch=True),
        StageInfo("models", "segtopo.models", "solve", ("name", "t", "p0", "method",
                                                        "normalise"), ("pool",),
                  "model steady states against the pooled CEDH", batch=True),
        StageInfo("simulate", "segtopo.vertex.experiments", "run_experiment", (), (),
                  "vertex-model simulations (segtopo.vertex)", batch=True),
    )
}
"""The stage registry: name -> :class:`StageInfo`."""

_PER_STACK = ("segment", "labels", "topology", "cedh", "track", "sigma", "a_n", "figures")
_SECTIONS = ("segment", "topology", "cedh", "track", "sigma", "a_n", "figures", "models",
             "simulate")
_TIMELAPSE_STAGES = ("track", "sigma", "a_n")
_SKIPPABLE = ("track", "figures", "models", "simulate")
"""Stages ``[scene] skip`` may leave out (skipping track leaves out sigma and a_n too)."""


def _stage_function(name: str):
    info = STAGES[name]
    module = importlib.import_module(info.module)
    return getattr(module, info.function)


def stage_available(name: str) -> str | None:
    """Return None when stage ``name`` can run, else the reason it cannot (one line)."""
    info = STAGES[name]
    try:
        module = importlib.import_module(info.module)
    except ModuleNotFoundError as exc:
        if exc.name and info.module.startswith(exc.name):
            return f"{info.module} is not part of this segtopo yet"
        raise
    if not hasattr(module, info.function):
        return f"{info.module}.{info.function} is not part of this segtopo yet"
    if name == "figures":
        try:
            importlib.import_module("segtopo.figures.images")
        except ModuleNotFoundError:
            return "segtopo.figures.images is not part of this segtopo yet"
    return None


_PARAM_CLASSES: dict[str, type] = {}


def _param_fields(func, supplied) -> list[tuple[str, object, object]]:
    sig = inspect.signature(func)
    try:
        hints = typing.get_type_hints(func)
    except Exception:  # an annotation that cannot be resolved: accept any value
        hints = {}
    out = []
    for p in sig.parameters.values():
        if p.kind not in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD):
            continue
        if p.default is p.empty or p.name in supplied:
            continue
        out.append((p.name, hints.get(p.name, typing.Any), p.default))
    return out


def stage_params(name: str) -> type:
    """Return the frozen dataclass of the parameters of stage ``name``.

    Its fields are the keyword arguments (with defaults) of the stage function, minus the
    ones the pipeline supplies itself (:attr:`StageInfo.supplied`), with the function's
    own annotations and defaults.

    Raises
    ------
    InputError
        The stage does not exist, or is not available in this installation.
    """
    if name in _PARAM_CLASSES:
        return _PARAM_CLASSES[name]
    if name not in STAGES:
        raise InputError(f"unknown stage {name!r}; valid stages are: {', '.join(STAGES)}")
    reason = stage_available(name)
    if reason:
        raise InputError(f"stage {name!r} is not available: {reason}")
    fields = []
    for pname, hint, default in _param_fields(_stage_function(name), STAGES[name].supplied):
        if isinstance(default, list | dict | set | np.ndarray):
            fields.append((pname, hint, dataclasses.field(
                default_factory=lambda d=default: type(d)(d))))
        else:
            fields.append((pname, hint, dataclasses.field(default=default)))
    cls = dataclasses.make_dataclass(
        "".join(part.capitalize() for part in name.split("_")) + "Params", fields, frozen=True
    )
    cls.__doc__ = (f"Parameters of the {name!r} stage: the keyword arguments of "
                   f"{STAGES[name].module}.{STAGES[name].function}.")
    _PARAM_CLASSES[name] = cls
    return cls


class _Mismatch(Exception):
    pass


def _type_name(hint) -> str:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(hint) if a is not type(None))
    if origin in (tuple, list):
        raw = typing.get_args(hint)
        args = [a for a in raw if a is not Ellipsis]
        plural = {bool: "booleans", int: "integers", float: "numbers", str: "strings"}
        what = plural.get(args[0], "values") if args else "values"
        count = len(args) if origin is tuple and Ellipsis not in raw and args else None
        return f"a list of {count} {what}" if count else f"a list of {what}"
    if origin is typing.Literal:
        return "one of " + ", ".join(map(repr, typing.get_args(hint)))
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(
        hint, getattr(hint, "__name__", str(hint)))


def _coerce(value, hint):
    """Return ``value`` converted to ``hint`` (TOML types), or raise _Mismatch."""
    if hint is typing.Any:
        return value
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a)
            except _Mismatch:
                pass
        raise _Mismatch
    if origin is typing.Literal:
        if value in args:
            return value
        raise _Mismatch
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise _Mismatch
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise _Mismatch
    if hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        raise _Mismatch
    if hint is str:
        if isinstance(value, str):
            return value
        raise _Mismatch
    if origin in (tuple, list):
        if not isinstance(value, list):
            raise _Mismatch
        if origin is tuple and args and Ellipsis not in args:
            if len(value) != len(args):
                raise _Mismatch
            return tuple(_coerce(v, a) for v, a in zip(value, args, strict=False))
        elem = args[0] if args else typing.Any
        seq = [_coerce(v, elem) for v in value]
        return tuple(seq) if origin is tuple else seq
    if isinstance(hint, type):
        if hint in (np.ndarray, pd.DataFrame):
            raise _Mismatch
        if isinstance(value, hint):
            return value
        raise _Mismatch
    return value


def _example(default, hint) -> str:
    if default is None or default is inspect.Parameter.empty:
        base = {bool: "true", int: "1", float: "1.0", str: '"text"'}
        for a in (typing.get_args(hint) or (hint,)):
            if a in base:
                return base[a]
            if typing.get_origin(a) is tuple:
                return "[4, 9]"
        return "1.0"
    if isinstance(default, bool):
        return "true" if default else "false"
    if isinstance(default, tuple | list):
        return json.dumps(list(default))
    if isinstance(default, str):
        return json.dumps(default)
    return repr(default)


# ======================================================================================
# scene files
# ======================================================================================


class _SceneText:
    """Locate keys of a TOML scene in its text, for line numbers in error messages."""

    _header = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\"' -]+?)\s*\]\]?\s*(#.*)?$")

    def __init__(self, source, text: str | None):
        self.source = source
        self.lines = (text or "").splitlines()

    def line(self, section: str | None, key: str | None = None, index: int = 0) -> int | None:
        """Line (1-based) of ``key`` in ``[section]`` (the ``index``-th ``[[section]]``)."""
        current, count = None, {}
        key_re = re.compile(rf"^\s*[\"']?{re.escape(key)}[\"']?\s*=") if key else None
        for i, raw in enumerate(self.lines, 1):
            m = self._header.match(raw)
            if m:
                name = m.group(2).strip().replace('"', "").replace("'", "")
                if m.group(1) == "[[":
                    count[name] = count.get(name, -1) + 1
                    current = (name, count[name])
                else:
                    current = (name, 0)
                if key is None and current == (section, index):
                    return i
                continue
            if key_re is not None and key_re.match(raw):
                if (section is None and current is None) or current == (section, index):
                    return i
        return None

    def where(self, section: str | None, key: str | None = None, index: int = 0) -> str:
        """``"file:line: [section] key"``-style prefix for a message."""
        src = os.fspath(self.source) if self.source is not None else "scene"
        line = self.line(section, key, index)
        loc = f"{src}:{line}" if line else src
        if section == "inputs":
            sec = f"[[inputs]] #{index + 1}"
        else:
            sec = f"[{section}]" if section else "top level"
        return f"{loc}: {sec}" + (f" {key}" if key else "")


@dataclasses.dataclass(frozen=True)
class InputSpec:
    """One ``[[inputs]]`` table of a scene.

    Attributes
    ----------
    path : str
        A file, a folder or a glob (``*``, ``?``, ``[...]``, ``**``), relative to the scene
        file's folder. Each matching file is one stack; a matching folder is one stack of
        frame files (sorted by name), or, for a Tissue Analyzer folder, one single-image
        stack per image sub-folder.
    kind : str
        ``"raw"`` (membrane images: segmented), ``"labels"`` (label images: not
        segmented), ``"tissue_analyzer"`` (hand-corrected skeletons), ``"ctc"`` (a Cell
        Tracking Challenge folder of ``mask*.tif`` / ``man_track*.tif`` label frames), or
        ``"auto"`` (default: Tissue Analyzer layout -> tissue_analyzer; ``*_masks.*``,
        ``mask*``, ``man_seg*``, ``man_track*`` -> labels; otherwise raw).
    name : str
        The stack's name when ``path`` is one file or folder holding one stack; otherwise
        the prefix of the stack names of this input (``"<name>-<stem>"``). By default the
        stack names are the file stems (folder names for folders of frames).
    axes : str, optional
        Override of the stored axes (letters of ``TZCYX``).
    pixel_size : float, optional
        Microns per pixel (overrides the metadata); adds physical units to cell tables.
    frame_interval : float, optional
        Seconds between frames (overrides the metadata); adds per-hour rates to sigma_n.
    projection : str
        ``"max"`` or ``"mean"`` surface projection of Z-stacks.
    channel : int
        Channel of multi-channel images.
    correction : str, optional
        Manual-correction mask of each raw stack (see :func:`segtopo.segment.segment`):
        a path, ``{stem}`` / ``{name}`` standing for the stack's file stem / name. A 2D
        mask is used for every frame, a stack gives one per frame.
    mask : str, optional
        Tissue mask of each stack (non-zero = tissue), same placeholders; outside the
        mask is background for segmentation and makes cells border cells.
    """

    path: str
    kind: str = "auto"
    name: str = ""
    axes: str | None = None
    pixel_size: float | None = None
    frame_interval: float | None = None
    projection: str = "max"
    channel: int = 0
    correction: str | None = None
    mask: str | None = None


@dataclasses.dataclass(frozen=True)
class Scene:
    """A parsed, validated scene.

    Attributes
    ----------
    name : str
    source : Path or None
        The scene file (None for an implicit scene built from a path).
    root : Path
        Folder that relative input paths start from.
    inputs : tuple of InputSpec
    params : dict of str -> dataclass
        Resolved parameters of every available per-stack stage.
    sections : frozenset of str
        Stage sections present in the file.
    skip : tuple of str
        Stages the scene asks to leave out.
    models : dict or None
        The ``[models]`` section (None when absent).
    simulate : list of dict or None
        The vertex simulations of ``[simulate]`` / ``[[simulate]]`` (None when absent).
    ignored : tuple of (str, str)
        Sections of stages not available in this installation, with the reason.
    text : str
        The scene file's text (recorded in the manifest).
    """

    name: str
    source: Path | None
    root: Path
    inputs: tuple
    params: dict
    sections: frozenset = frozenset()
    skip: tuple = ()
    models: dict | None = None
    simulate: list | None = None
    ignored: tuple = ()
    text: str = ""
    description: str = ""

    def resolved(self) -> dict:
        """Return the scene with every default filled in (JSON-friendly)."""
        return {
            "name": self.name,
            "description": self.description,
            "source": os.fspath(self.source) if self.source else None,
            "root": os.fspath(self.root),
            "inputs": [dataclasses.asdict(i) for i in self.inputs],
            "stages": {k: _jsonable(dataclasses.asdict(v)) for k, v in self.params.items()},
            "skip": list(self.skip),
            "models": _jsonable(self.models),
            "simulate": _jsonable(self.simulate),
        }


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating | float):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, Path):
        return os.fspath(obj)
    return obj


def _build_params(cls, given: dict, text: _SceneText, section: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [k for k in given if k not in fields]
    if unknown:
        k = unknown[0]
        raise InputError(
            f"{text.where(section, k)}: unknown key {k!r}; valid keys are: "
            f"{', '.join(fields) or '(none: leave the section empty)'}"
        )
    hints = typing.get_type_hints(cls)
    values = {}
    for k, v in given.items():
        hint = hints.get(k, typing.Any)
        try:
            values[k] = _coerce(v, hint)
        except _Mismatch:
            f = fields[k]
            default = f.default if f.default is not dataclasses.MISSING else None
            raise InputError(
                f"{text.where(section, k)} = {_toml_repr(v)}: expected {_type_name(hint)}; "
                f"write e.g. {k} = {_example(default, hint)}"
            ) from None
    return cls(**values)


def _toml_repr(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_repr(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{...}"
    return repr(v)


def load_scene(path) -> Scene:
    """Read and validate a scene file.

    Parameters
    ----------
    path : str or Path
        A TOML scene (format: ``pipelines/README.md``).

    Returns
    -------
    Scene

    Raises
    ------
    InputError
        Missing file, TOML syntax error (with its line), unknown section or key (the valid
        ones are listed), wrong value type, missing input or a glob matching nothing,
        contradictory options. The message names the file, the line and key, and the fix.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such scene file; check the path")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file (scene files are UTF-8 TOML)") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(
            f"{path}: not valid TOML ({exc}); fix the syntax there (format: pipelines/README.md)"
        ) from None
    return _scene_from_dict(data, source=path, root=path.resolve().parent, text=text)


def _scene_from_dict(data: dict, *, source, root: Path, text: str = "") -> Scene:
    st = _SceneText(source, text)
    valid_top = (*_TOP_KEYS, *_SECTIONS)
    for key, value in data.items():
        if key not in valid_top:
            raise InputError(
                f"{st.where(None, key) if st.line(None, key) else st.where(key)}: unknown "
                f"section {key!r}; valid sections are: {', '.join(valid_top)}"
            )
        if key not in ("inputs", "simulate") and not isinstance(value, dict):
            raise InputError(f"{st.where(None, key)}: {key!r} must be a table [{key}]")
    scene_sec = data.get("scene", {})
    for k in scene_sec:
        if k not in _SCENE_KEYS:
            raise InputError(f"{st.where('scene', k)}: unknown key {k!r}; valid keys are: "
                             f"{', '.join(_SCENE_KEYS)}")
    name = scene_sec.get("name", Path(source).stem if source else "scene")
    if not isinstance(name, str) or not name:
        raise InputError(f"{st.where('scene', 'name')}: must be a non-empty string")
    description = scene_sec.get("description", "")
    if not isinstance(description, str):
        raise InputError(f"{st.where('scene', 'description')}: must be a string")
    skip = scene_sec.get("skip", [])
    if not isinstance(skip, list) or not all(isinstance(s, str) for s in skip):
        raise InputError(f"{st.where('scene', 'skip')} = {_toml_repr(skip)}: expected a list "
                         f'of stage names; write e.g. skip = ["figures"]')
    for s in skip:
        if s not in STAGES:
            raise InputError(
                f"{st.where('scene', 'skip')}: unknown stage {s!r}; stages that can be skipped "
                f"are: {', '.join(_SKIPPABLE)}"
            )
        if s not in _SKIPPABLE:
            raise InputError(
                f"{st.where('scene', 'skip')}: stage {s!r} cannot be skipped (later stages "
                "read its output; segmentation follows from the input kind); remove it from "
                f"skip (stages that can be skipped: {', '.join(_SKIPPABLE)})")

    raw_inputs = data.get("inputs", [])
    if isinstance(raw_inputs, dict):
        raw_inputs = [raw_inputs]
    if not isinstance(raw_inputs, list):
        raise InputError(f"{st.where(None, 'inputs')}: write inputs as [[inputs]] tables")
    inputs = []
    ifields = {f.name: f for f in dataclasses.fields(InputSpec)}
    ihints = typing.get_type_hints(InputSpec)
    for i, tbl in enumerate(raw_inputs):
        if not isinstance(tbl, dict):
            raise InputError(f"{st.where('inputs', None, i)}: must be a table with a path")
        for k, v in tbl.items():
            if k not in ifields:
                raise InputError(f"{st.where('inputs', k, i)}: unknown key {k!r}; valid keys "
                                 f"are: {', '.join(ifields)}")
            try:
                tbl[k] = _coerce(v, ihints[k])
            except _Mismatch:
                d = ifields[k].default
                raise InputError(
                    f"{st.where('inputs', k, i)} = {_toml_repr(v)}: expected "
                    f"{_type_name(ihints[k])}; write e.g. {k} = "
                    f"{_example(None if d is dataclasses.MISSING else d, ihints[k])}"
                ) from None
        if "path" not in tbl:
            raise InputError(f"{st.where('inputs', None, i)}: has no path; add e.g. "
                             'path = "images/*.tif"')
        spec = InputSpec(**tbl)
        _check_input_spec(spec, st, i)
        inputs.append(spec)

    params, ignored = {}, []
    sections = frozenset(k for k in data if k in _SECTIONS)
    for stage in ("segment", "topology", "cedh", "track", "sigma", "a_n", "figures"):
        given = data.get(stage, {})
        reason = stage_available(stage)
        if reason:
            if stage in data:
                ignored.append((stage, reason))
            continue
        params[stage] = _build_params(stage_params(stage), given, st, stage)
    models = _check_models(data["models"], st) if "models" in data else None
    simulate = None
    if "simulate" in data:
        if stage_available("simulate"):
            ignored.append(("simulate", stage_available("simulate")))
        else:
            simulate = _check_simulate(data["simulate"], st)

    # contradictions
    if not inputs and models is None and simulate is None:
        raise InputError(
            f"{source or 'scene'}: nothing to do: no [[inputs]], no [models], no [simulate]; "
            'add an [[inputs]] table with a path (e.g. path = "images/*.tif")'
        )
    kinds = {i.kind for i in inputs}
    if "segment" in data and data["segment"] and inputs and kinds <= {"labels",
                                                                      "tissue_analyzer", "ctc"}:
        raise InputError(
            f"{st.where('segment')}: the scene sets segmentation parameters but every input is "
            "already labelled (kind = labels / tissue_analyzer / ctc); remove [segment] or set "
            'kind = "raw" on the inputs to segment'
        )
    if models is not None and not inputs and models.get("fit"):
        raise InputError(
            f"{st.where('models', 'fit')}: fit = true needs observed data but the scene has no "
            "[[inputs]]; add inputs or set fit = false for a model-only study"
        )
    return Scene(
        name=name, source=Path(source) if source else None, root=Path(root),
        inputs=tuple(inputs), params=params, sections=sections, skip=tuple(skip),
        models=models, simulate=simulate, ignored=tuple(ignored), text=text,
        description=description,
    )


def _check_input_spec(spec: InputSpec, st: _SceneText, i: int):
    if spec.kind not in INPUT_KINDS:
        raise InputError(f"{st.where('inputs', 'kind', i)} = {spec.kind!r}: unknown kind; "
                         f"valid kinds are: {', '.join(INPUT_KINDS)}")
    if spec.projection not in ("max", "mean"):
        raise InputError(f"{st.where('inputs', 'projection', i)} = {spec.projection!r}: "
                         'write projection = "max" or "mean"')
    if not spec.path:
        raise InputError(f"{st.where('inputs', 'path', i)}: is empty; give a file, folder or glob")
    for k in ("pixel_size", "frame_interval"):
        v = getattr(spec, k)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InputError(f"{st.where('inputs', k, i)} = {v!r}: must be > 0; write e.g. "
                             f"{k} = 0.5")
    if spec.channel < 0:
        raise InputError(f"{st.where('inputs', 'channel', i)} = {spec.channel}: must be >= 0")
    if spec.axes is not None and (not set(spec.axes.upper()) <= set("TZCSYX")
                                  or "Y" not in spec.axes.upper() or "X" not in spec.axes.upper()):
        raise InputError(f"{st.where('inputs', 'axes', i)} = {spec.axes!r}: give one letter per "
                         'dimension from T, Z, C, Y, X, e.g. axes = "TYX"')
    if spec.correction is not None and spec.kind in ("labels", "tissue_analyzer", "ctc"):
        raise InputError(
            f"{st.where('inputs', 'correction', i)}: a correction mask only applies to raw "
            f"images that are segmented, but kind = {spec.kind!r}; remove correction or set "
            'kind = "raw"'
        )
    if spec.kind == "tissue_analyzer" and (spec.axes or spec.projection != "max" or spec.channel):
        key = "axes" if spec.axes else ("projection" if spec.projection != "max" else "channel")
        raise InputError(
            f"{st.where('inputs', key, i)}: Tissue Analyzer skeletons are 2D single-channel "
            f"images, so {key} does not apply; remove it"
        )


def _check_models(section: dict, st: _SceneText) -> dict:
    from segtopo import models as M

    valid = ("names", "classes", "fit", *M.MODELS)
    out = {"names": ["proliferation", "gibson"], "classes": None, "fit": False, "params": {}}
    for k, v in section.items():
        if k not in valid:
            raise InputError(f"{st.where('models', k)}: unknown key {k!r}; valid keys are: "
                             f"names, classes, fit, and one [models.<name>] table per model "
                             f"({', '.join(M.MODELS)})")
        if k == "names":
            if not isinstance(v, list) or not all(isinstance(x, str) for x in v) or not v:
                raise InputError(f"{st.where('models', k)} = {_toml_repr(v)}: expected a list "
                                 f'of model names; write e.g. names = ["proliferation"]')
            for x in v:
                if x not in M.MODELS:
                    raise InputError(f"{st.where('models', k)}: unknown model {x!r}; valid "
                                     f"models are: {', '.join(M.MODELS)}")
            out["names"] = list(v)
        elif k == "classes":
            try:
                out["classes"] = list(_coerce(v, tuple[int, int]))
            except _Mismatch:
                raise InputError(f"{st.where('models', k)} = {_toml_repr(v)}: expected a list "
                                 "of 2 integers; write e.g. classes = [4, 9]") from None
        elif k == "fit":
            if not isinstance(v, bool):
                raise InputError(f"{st.where('models', k)} = {_toml_repr(v)}: expected true or "
                                 "false; write e.g. fit = true")
            out["fit"] = v
        else:
            if not isinstance(v, dict):
                raise InputError(f"{st.where('models', k)}: write the parameters of model {k!r} "
                                 f"as a table [models.{k}]")
            allowed = M.MODELS[k].params
            for pk in v:
                if pk not in allowed:
                    raise InputError(
                        f"{st.where('models.' + k, pk)}: unknown parameter {pk!r} of model {k!r};"
                        f" valid parameters are: {', '.join(allowed) or '(none)'}"
                    )
            out["params"][k] = dict(v)
    for k in out["params"]:
        if k not in out["names"]:
            out["names"].append(k)
    for name in out["names"]:  # build each model once, so bad values fail now
        try:
            M.make_model(name, classes=tuple(out["classes"] or (4, 9)),
                         **out["params"].get(name, {}))
        except InputError as exc:
            raise InputError(f"{st.where('models.' + name if name in out['params'] else 'models')}"
                             f": {exc}") from None
    return out


_SIM_KEYS = ("name", "experiment", "params", "frames", "pixel_size")


def _check_simulate(section, st: _SceneText) -> list[dict]:
    """Validate ``[simulate]`` (or several ``[[simulate]]``) against the experiment configs."""
    VE = importlib.import_module("segtopo.vertex.energy")
    from segtopo.vertex import experiments as VX

    tables = section if isinstance(section, list) else [section]
    configs = {"growing": VX.GrowingConfig, "t1": VX.T1Config}
    out, names = [], set()
    for i, tbl in enumerate(tables):
        sec, idx = ("simulate", i) if isinstance(section, list) else ("simulate", 0)
        if not isinstance(tbl, dict):
            raise InputError(f"{st.where(sec, None, idx)}: must be a table")
        exp = tbl.get("experiment", "growing")
        if exp not in configs:
            raise InputError(f"{st.where(sec, 'experiment', idx)} = {_toml_repr(exp)}: unknown "
                             f"experiment; valid experiments are: {', '.join(configs)}")
        cfg = configs[exp]
        hints = typing.get_type_hints(cfg)
        fields = {f.name: f for f in dataclasses.fields(cfg)}
        spec = {"experiment": exp, "options": {}, "params": {}, "frames": False,
                "pixel_size": 0.08}
        for k, v in tbl.items():
            if k == "experiment":
                continue
            if k not in _SIM_KEYS and k not in fields:
                raise InputError(f"{st.where(sec, k, idx)}: unknown key {k!r}; valid keys for "
                                 f"experiment {exp!r} are: "
                                 f"{', '.join([*_SIM_KEYS, *fields])}")
            if k == "params":
                if not isinstance(v, dict):
                    raise InputError(f"{st.where(sec, k, idx)}: write the mechanics as a table "
                                     "[simulate.params]")
                vh = typing.get_type_hints(VE.VertexParams)
                for pk, pv in v.items():
                    if pk not in vh:
                        raise InputError(
                            f"{st.where(sec + '.params', pk, idx)}: unknown vertex parameter "
                            f"{pk!r}; valid parameters are: {', '.join(vh)}")
                    try:
                        spec["params"][pk] = _coerce(pv, vh[pk])
                    except _Mismatch:
                        raise InputError(f"{st.where(sec + '.params', pk, idx)} = "
                                         f"{_toml_repr(pv)}: expected {_type_name(vh[pk])}"
                                         ) from None
                continue
            hint = {"name": str, "frames": bool, "pixel_size": float}.get(k) or hints[k]
            try:
                val = _coerce(v, hint)
            except _Mismatch:
                d = fields[k].default if k in fields else None
                raise InputError(f"{st.where(sec, k, idx)} = {_toml_repr(v)}: expected "
                                 f"{_type_name(hint)}; write e.g. {k} = {_example(d, hint)}"
                                 ) from None
            if k in fields:
                spec["options"][k] = val
            else:
                spec[k] = val
        try:  # the experiment's own checks, now rather than after the images
            cfg(**spec["options"])
            VE.VertexParams(**spec["params"])
        except (InputError, TypeError, ValueError) as exc:
            raise InputError(f"{st.where(sec, None, idx)}: {exc}") from None
        name = spec.get("name") or f"{exp}_seed{spec['options'].get('seed', 0)}"
        if name in names:
            raise InputError(f"{st.where(sec, 'name', idx)}: two simulations are named {name!r};"
                             " give each [[simulate]] a distinct name")
        names.add(name)
        spec["name"] = _safe_name(name)
        out.append(spec)
    return out


def implicit_scene(path, *, kind: str = "auto", axes: str | None = None,
                   pixel_size: float | None = None, frame_interval: float | None = None,
                   segment: dict | None = None) -> Scene:
    """Return the scene ``segtopo run PATH`` runs on a raw image, stack or folder of frames.

    Segment -> cell table -> CEDH (+ tracking, sigma_n and T1 for >= 2 frames) with figures,
    written straight into the output folder (no per-stack sub-folder).

    Parameters
    ----------
    path : str or Path
        A raw image, a (T, Y, X) stack, a folder of frames, or a labelled / Tissue Analyzer
        input (``kind``).
    kind, axes, pixel_size, frame_interval
        As in :class:`InputSpec`.
    segment : dict, optional
        Keyword arguments of :func:`segtopo.segment.segment`.

    Returns
    -------
    Scene
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file or folder; check the path")
    st = _SceneText(None, "")
    spec = InputSpec(path=os.fspath(p.resolve()), kind=kind, axes=axes, pixel_size=pixel_size,
                     frame_interval=frame_interval)
    _check_input_spec(spec, st, 0)
    params = {}
    for stage in ("segment", "topology", "cedh", "track", "sigma", "a_n", "figures"):
        if stage_available(stage):
            continue
        given = (segment or {}) if stage == "segment" else {}
        params[stage] = _build_params(stage_params(stage), dict(given), st, stage)
    return Scene(name=p.stem or p.name, source=None, root=p.resolve().parent, inputs=(spec,),
                 params=params, text="", description=f"segtopo run {p}")


# ======================================================================================
# planning: stacks and the stages each needs
# ======================================================================================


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


def _natural(s: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", s)]


_LABEL_NAME = re.compile(r"(_masks?$|^mask\d*$|^man_(seg|track)\d*$|_labels?$|^labels?$)", re.I)


def _stem(p: Path) -> str:
    name = p.name
    for suf in (".ome.tiff", ".ome.tif", ".tiff", ".tif", ".png"):
        if name.lower().endswith(suf):
            return name[: -len(suf)]
    return p.stem


def _auto_kind(p: Path) -> str:
    from segtopo import io

    if p.is_dir():
        if io.find_tissue_analyzer(p):
            return "tissue_analyzer"
        files = [f for f in p.iterdir() if f.suffix.lower() in io.IMAGE_SUFFIXES]
        if files and all(_LABEL_NAME.search(_stem(f)) for f in files):
            return "labels"
        return "raw"
    return "labels" if _LABEL_NAME.search(_stem(p)) else "raw"


def _safe_name(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", s).strip("._") or "stack"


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
    from segtopo import io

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
        kind = "labels" if kind == "ctc" else kind
        if m.is_dir():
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
            dtype=str(info.dtype),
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


def describe_plan(plan: Plan) -> str:
    """Return the plan as text: the stacks, the stages that run and those skipped, and why."""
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
    return "\n".join(lines)


# ======================================================================================
# hashing and cache records
# ======================================================================================


def _sha256_file(path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while True:
            b = fh.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def _key(*parts) -> str:
    blob = json.dumps(_jsonable(list(parts)), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def _record_path(folder: Path, stage: str) -> Path:
    return folder / _CACHE / f"{stage}.json"


def _valid_record(folder: Path, stage: str, key: str) -> dict | None:
    p = _record_path(folder, stage)
    try:
        rec = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if rec.get("key") != key:
        return None
    for rel, digest in rec.get("outputs", {}).items():
        f = folder / rel
        if not f.is_file() or _sha256_file(f) != digest:
            return None
    return rec


def _drop_record(folder: Path, stage: str) -> None:
    """Forget a stage's record and delete the outputs it lists (they are being redone)."""
    p = _record_path(folder, stage)
    try:
        rec = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        rec = {}
    p.unlink(missing_ok=True)
    for rel in rec.get("outputs", {}):
        with contextlib.suppress(OSError):
            (folder / rel).unlink()


def _write_record(folder: Path, stage: str, key: str, outputs: Iterable[str], seconds: float):
    rec = {"stage": stage, "key": key, "seconds": round(seconds, 6),
           "outputs": {rel: _sha256_file(folder / rel) for rel in sorted(outputs)},
           "segtopo": __version__}
    write_json(_record_path(folder, stage), rec)


# ======================================================================================
# per-stack stage runners (run in worker processes)
# ======================================================================================


def _iter_raw_frames(stack: Stack) -> Iterator[np.ndarray]:
    from segtopo import io

    for src in stack.sources:
        yield from io.iter_frames(src, axes=stack.axes, projection=stack.projection,
                                  channel=stack.channel)


def _iter_input_labels(stack: Stack) -> Iterator[np.ndarray]:
    from segtopo import io

    if stack.kind == "tissue_analyzer":
        yield io.read_tissue_analyzer(Path(stack.sources[0]).parent)
        return
    for src in stack.sources:
        yield from io.iter_label_frames(src, axes=stack.axes)


def _aux_frames(path: str | None, n_frames: int):
    """A 2D auxiliary image (the same for every frame) or a lazy iterator of frames."""
    if path is None:
        return None
    from segtopo import io

    info = io.image_info(path)
    if info.n_frames == 1:
        return next(io.iter_frames(path))
    if info.n_frames != n_frames:
        raise InputError(f"{path}: has {info.n_frames} frames but the stack has {n_frames}; give "
                         "one frame (used for all) or one per frame")
    return io.iter_frames(path)


def _per_frame(aux, n_frames: int) -> Iterator:
    if aux is None or isinstance(aux, np.ndarray):
        for _ in range(n_frames):
            yield aux
    else:
        yield from aux


class _LabelOverflow(Exception):
    pass


def _write_label_stack(path: Path, frames: Iterable[np.ndarray], *, n_frames: int, shape,
                       dtype=np.uint16) -> None:
    """Stream label frames into one compressed TIFF (one page per frame), atomically."""
    import tifffile

    top = np.iinfo(dtype).max

    def pages():
        count = 0
        for lab in frames:
            lab = np.asarray(lab)
            if lab.shape != tuple(shape):
                raise InputError(f"frame {count} has shape {lab.shape}, expected {tuple(shape)}")
            if lab.size and int(lab.max()) > top:
                raise _LabelOverflow
            count += 1
            yield lab.astype(dtype, copy=False)
        if count != n_frames:
            raise InputError(f"expected {n_frames} frames, read {count}")

    full = (n_frames, *shape) if n_frames > 1 else tuple(shape)
    axes = "TYX" if n_frames > 1 else "YX"
    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, pages(), shape=full, dtype=dtype, compression="zlib",
                         photometric="minisblack", metadata={"axes": axes})


def _labels_frames(folder: Path) -> Iterator[np.ndarray]:
    """The label frames of a stack's ``labels.tif``, one page at a time."""
    import tifffile

    with tifffile.TiffFile(folder / "labels.tif") as tif:
        for page in tif.pages:
            yield page.asarray().astype(np.int32, copy=False)


def _read_frame(folder: Path, k: int) -> np.ndarray:
    import tifffile

    with tifffile.TiffFile(folder / "labels.tif") as tif:
        return tif.pages[min(k, len(tif.pages) - 1)].asarray().astype(np.int32)


def _run_segment(stack: Stack, folder: Path, kw: dict) -> list[str]:
    from segtopo import segment as S

    def frames(dtype):
        corr = _aux_frames(stack.correction, stack.n_frames)
        mask = _aux_frames(stack.mask, stack.n_frames)
        for img, c, m in zip(_iter_raw_frames(stack), _per_frame(corr, stack.n_frames),
                             _per_frame(mask, stack.n_frames), strict=False):
            yield S.segment(img, correction=c, mask=None if m is None else np.asarray(m) != 0,
                            **kw)

    try:
        _write_label_stack(folder / "labels.tif", frames(np.uint16), n_frames=stack.n_frames,
                           shape=stack.shape)
    except _LabelOverflow:
        _write_label_stack(folder / "labels.tif", frames(np.uint32), n_frames=stack.n_frames,
                           shape=stack.shape, dtype=np.uint32)
    return ["labels.tif"]


def _run_labels(stack: Stack, folder: Path, kw: dict) -> list[str]:
    try:
        _write_label_stack(folder / "labels.tif", _iter_input_labels(stack),
                           n_frames=stack.n_frames, shape=stack.shape)
    except _LabelOverflow:
        _write_label_stack(folder / "labels.tif", _iter_input_labels(stack),
                           n_frames=stack.n_frames, shape=stack.shape, dtype=np.uint32)
    return ["labels.tif"]


def _run_topology(stack: Stack, folder: Path, kw: dict) -> list[str]:
    from segtopo import topology as T

    mask = _aux_frames(stack.mask, stack.n_frames)
    tables = [
        T.cell_table(lab, frame=t, pixel_size=stack.pixel_size,
                     mask=None if m is None else np.asarray(m) != 0, **kw)
        for t, (lab, m) in enumerate(zip(_labels_frames(folder),
                                         _per_frame(mask, stack.n_frames), strict=False))
    ]
    cells = pd.concat(tables, ignore_index=True)
    write_csv(folder / "cells.csv", cells)
    return ["cells.csv"]


def _read_cells(folder: Path) -> pd.DataFrame:
    return pd.read_csv(folder / "cells.csv")


def _run_cedh(stack: Stack, folder: Path, kw: dict) -> list[str]:
    from segtopo import stats

    write_csv(folder / "cedh.csv", stats.cedh(_read_cells(folder), **kw))
    return ["cedh.csv"]


_TRACK_FILES = ("tracks.csv", "divisions.csv", "t1.csv", "res_track.txt")


def _run_track(stack: Stack, folder: Path, kw: dict) -> list[str]:
    from segtopo import track as TR

    topo = kw.pop("_topology", {})
    kw = {**kw, "background": topo.get("background", 0),
          "min_contact": topo.get("min_contact", 1)}
    for old in folder.glob("mask*.tif"):  # masks of an earlier, different tracking
        old.unlink()
    TR.track_labels_to_dir(_labels_frames(folder), folder, n_frames=stack.n_frames,
                           frame_interval=stack.frame_interval, figures=False,
                           pixel_size=stack.pixel_size, **kw)
    files = sorted(p.name for p in folder.glob("mask*.tif"))
    files += [n for n in (*_TRACK_FILES, "drift.csv", "tracks.parquet", "divisions.parquet")
              if (folder / n).is_file()]
    missing = [n for n in _TRACK_FILES if n not in files]
    if missing:
        raise RuntimeError(f"tracking wrote no {', '.join(missing)}")
    return files


def _json_clean(d: dict) -> dict:
    return _jsonable(d)


def _run_sigma(stack: Stack, folder: Path, kw: dict) -> list[str]:
    from segtopo import stats

    tracks = pd.read_csv(folder / "tracks.csv")
    divisions = pd.read_csv(folder / "divisions.csv")
    sigma = stats.sigma_table(tracks, divisions, frame_interval=stack.frame_interval, **kw)
    write_csv(folder / "sigma.csv", sigma)
    fit = stats.fit_sigma(sigma, confidence=kw.get("confidence", 0.95))
    write_json(folder / "sigma_fit.json", _json_clean(fit))
    return ["sigma.csv", "sigma_fit.json"]


def _run_a_n(stack: Stack, folder: Path, kw: dict) -> list[str]:
    from segtopo import stats

    tracks = pd.read_csv(folder / "tracks.csv")
    t1 = pd.read_csv(folder / "t1.csv")
    write_csv(folder / "a_n.csv", stats.a_n_table(tracks, t1, **kw))
    return ["a_n.csv"]


def _first_raw_frame(stack: Stack, k: int):
    if stack.kind == "tissue_analyzer" and stack.image:  # the raw image beside its folder
        from segtopo import io

        with contextlib.suppress(InputError):
            img = next(io.iter_frames(stack.image))
            return img if img.shape == tuple(stack.shape) else None
        return None
    if stack.kind != "raw":
        return None
    for i, img in enumerate(_iter_raw_frames(stack)):
        if i == k:
            return img
    return None


def _optional_module(name: str):
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name and name.startswith(exc.name):
            return None
        raise


def _for_plot(cedh: pd.DataFrame) -> pd.DataFrame:
    """A CEDH table whose intervals contain the fraction exactly (rounding at 0 and 1)."""
    f = cedh[C.FRACTION]
    return cedh.assign(**{C.CI_LOW: np.fmin(cedh[C.CI_LOW], f),
                          C.CI_HIGH: np.fmax(cedh[C.CI_HIGH], f)})


def _run_figures(stack: Stack, folder: Path, kw: dict) -> list[str]:
    from segtopo.figures import images as FI

    dpi, frame = int(kw.get("dpi", 120)), int(kw.get("frame", 0))
    frame = min(max(frame, 0), stack.n_frames - 1)
    labels = _read_frame(folder, frame)
    cells = _read_cells(folder)
    cells_f = cells[cells[C.FRAME] == frame]
    out = []
    fig = FI.plot_polygon_overlay(_first_raw_frame(stack, frame), labels, cells_f,
                                  title=f"{stack.name}, frame {frame}")
    save_figure(folder / "overlay.png", fig, dpi=dpi)
    out.append("overlay.png")
    fig = FI.plot_cedh(_for_plot(pd.read_csv(folder / "cedh.csv")), label=stack.name)
    save_figure(folder / "cedh.png", fig, dpi=dpi)
    out.append("cedh.png")
    return out + _tracking_figures(folder, dpi)


def _tracking_figures(folder: Path, dpi: int) -> list[str]:
    """Draw sigma_n and a_n figures from the tables in ``folder``; return the files written."""
    FT = _optional_module("segtopo.figures.tracking")
    out = []
    if FT is not None and (folder / "sigma.csv").is_file() and hasattr(FT, "plot_sigma"):
        with open(folder / "sigma_fit.json") as fh:
            fit = json.load(fh)
        save_figure(folder / "sigma.png", FT.plot_sigma(pd.read_csv(folder / "sigma.csv"),
                                                        fit), dpi=dpi)
        out.append("sigma.png")
    if FT is not None and (folder / "a_n.csv").is_file() and hasattr(FT, "plot_a_n"):
        save_figure(folder / "a_n.png", FT.plot_a_n(pd.read_csv(folder / "a_n.csv")), dpi=dpi)
        out.append("a_n.png")
    return out


_RUNNERS: dict[str, Callable] = {
    "segment": _run_segment,
    "labels": _run_labels,
    "topology": _run_topology,
    "cedh": _run_cedh,
    "track": _run_track,
    "sigma": _run_sigma,
    "a_n": _run_a_n,
    "figures": _run_figures,
}


def _stage_context(stage: str, stack: Stack, inputs: dict) -> dict:
    """What, besides parameters and upstream keys, a stage's result depends on."""
    if stage == "segment":
        return {"inputs": inputs["sources"], "correction": inputs.get("correction"),
                "mask": inputs.get("mask"), "axes": stack.axes, "projection": stack.projection,
                "channel": stack.channel, "n_frames": stack.n_frames}
    if stage == "labels":
        return {"inputs": inputs["sources"], "kind": stack.kind, "axes": stack.axes,
                "n_frames": stack.n_frames}
    if stage == "topology":
        return {"pixel_size": stack.pixel_size, "mask": inputs.get("mask")}
    if stage == "sigma":
        return {"frame_interval": stack.frame_interval}
    if stage == "track":
        return {"frame_interval": stack.frame_interval, "pixel_size": stack.pixel_size}
    if stage == "figures":
        return {"raw": inputs["sources"] if stack.kind == "raw" else inputs.get("image"),
                "name": stack.name}
    return {}


def _upstream(stage: str, stages: list[str]) -> list[str]:
    first = stages[0]
    needs = STAGES[stage].needs
    out = []
    for n in needs:
        n = first if n == "labels" else n
        if n in stages and n != stage:
            out.append(n)
    return out


def _job_params(stage: str, params: dict) -> dict:
    """The parameters a stage runs with (tracking shares the neighbour rule of topology)."""
    out = dict(params.get(stage, {}))
    if stage == "track":
        topo = params.get("topology", {})
        out["_topology"] = {"background": topo.get("background", 0),
                            "min_contact": topo.get("min_contact", 1)}
    return out


_WORKER_LOCK: list = []


def _worker_init(main_pid: int, workers_lock: str):  # pragma: no cover - in workers
    """Set up a worker process: die with the main process, one OpenCV thread, lock held.

    The worker holds a shared lock on ``workers_lock`` for its whole life, so a new run in
    the same folder waits until every worker of a killed run is gone; and it exits as soon
    as the main process ``main_pid`` is gone (checked every 0.2 s), so that no worker of
    a killed run goes on writing.
    """
    import fcntl
    import threading

    with contextlib.suppress(Exception):
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    with contextlib.suppress(Exception):
        import cv2

        cv2.setNumThreads(1)
    with contextlib.suppress(OSError):
        fh = open(workers_lock, "a")
        fcntl.flock(fh, fcntl.LOCK_SH)
        _WORKER_LOCK.append(fh)

    def watch():
        while True:
            time.sleep(0.2)
            try:
                os.kill(main_pid, 0)
            except ProcessLookupError:
                os._exit(70)
            except PermissionError:
                pass

    threading.Thread(target=watch, name="segtopo-parent-watch", daemon=True).start()


def _cpu_wait() -> float:
    """Seconds this thread has waited, runnable, for a CPU (Linux schedstat; 0 elsewhere)."""
    try:
        with open(f"/proc/self/task/{threading.get_native_id()}/schedstat") as fh:
            return int(fh.read().split()[1]) / 1e9
    except (OSError, ValueError, IndexError):
        return 0.0


def _run_stack(job: dict) -> dict:
    """Run (or take from the cache) every stage of one stack; never raises.

    Returns
    -------
    dict
        ``stack``, ``status`` ("ok" / "failed"), ``error`` (one line or None), ``inputs``
        (file -> SHA-256), ``stages`` (stage -> ``cached``, ``seconds``,
        ``computed_seconds``, ``key``), ``keys``, ``seconds``.
    """
    t_start, cpu_start, wait_start = time.perf_counter(), time.process_time(), _cpu_wait()
    stack = Stack(**job["stack"])
    folder = Path(job["folder"])
    out = {"stack": stack.name, "status": "ok", "error": None, "inputs": {}, "stages": {},
           "keys": {}, "seconds": 0.0, "kind": stack.kind, "n_frames": stack.n_frames}
    stage = "inputs"
    try:
        hashes = {"sources": [_sha256_file(s) for s in stack.sources]}
        out["inputs"] = dict(zip(stack.sources, hashes["sources"], strict=False))
        for aux in ("correction", "mask", "image"):
            p = getattr(stack, aux)
            if p:
                hashes[aux] = _sha256_file(p)
                out["inputs"][p] = hashes[aux]
        keys: dict[str, str] = {}
        stages = job["stages"]
        for stage in stages:
            params = job["params"].get(stage, {})
            key = _key(stage, params, job["version"], [keys[u] for u in _upstream(stage, stages)],
                       _stage_context(stage, stack, hashes))
            rec = _valid_record(folder, stage, key)
            if rec is not None:
                out["stages"][stage] = {"cached": True, "seconds": 0.0,
                                        "computed_seconds": rec.get("seconds"), "key": key}
            else:
                _drop_record(folder, stage)
                t0 = time.perf_counter()
                outputs = _RUNNERS[stage](stack, folder, dict(params))
                dt = time.perf_counter() - t0
                _write_record(folder, stage, key, outputs, dt)
                out["stages"][stage] = {"cached": False, "seconds": round(dt, 4),
                                        "computed_seconds": round(dt, 4), "key": key}
            keys[stage] = key
        out["keys"] = keys
    except Exception as exc:  # one failing stack never stops the batch
        msg = " ".join(str(exc).split()) or type(exc).__name__
        if not isinstance(exc, InputError):
            msg = f"{type(exc).__name__}: {msg}"
        out["status"] = "failed"
        out["error"] = f"{stage}: {msg}"
    out["seconds"] = round(time.perf_counter() - t_start, 4)
    out["cpu_seconds"] = round(time.process_time() - cpu_start, 4)
    out["cpu_wait_seconds"] = round(_cpu_wait() - wait_start, 4)
    return out


# ======================================================================================
# batch-level stages (main process)
# ======================================================================================


def _stack_folder(outdir: Path, plan: Plan, name: str) -> Path:
    return outdir if plan.flat else outdir / name


def _pool(outdir: Path, plan: Plan, ok: list[str], params: dict) -> list[str]:
    from segtopo import stats

    summary = outdir / _SUMMARY
    written = []
    cedh_kw = params.get("cedh", {})
    tables = []
    for i, name in enumerate(ok):
        cells = _read_cells(_stack_folder(outdir, plan, name))
        tables.append(cells.assign(**{C.FRAME: i, "_stack": name}))
    if tables:
        cells = pd.concat(tables, ignore_index=True)
        table = stats.cedh(cells, **cedh_kw)
        interior = cells[~cells[C.IS_BORDER].astype(bool)] if cedh_kw.get(
            "interior_only", True) else cells
        per_stack = interior.groupby(C.FRAME).size()
        by_stack = table[table[C.FRAME] >= 0].copy()
        by_stack.insert(0, "stack", [ok[i] for i in by_stack[C.FRAME]])
        by_stack["cells"] = [int(per_stack.get(i, 0)) for i in by_stack[C.FRAME]]
        by_stack = by_stack.drop(columns=[C.FRAME])
        pooled = table[table[C.FRAME] == -1].drop(columns=[C.FRAME]).reset_index(drop=True)
        pooled["cells"] = len(interior)
        pooled["stacks"] = len(ok)
        write_csv(summary / "cedh.csv", pooled)
        write_csv(summary / "cedh_by_stack.csv", by_stack)
        written += ["cedh.csv", "cedh_by_stack.csv"]
    sig = [n for n in ok if (_stack_folder(outdir, plan, n) / "sigma.csv").is_file()
           and "sigma" in plan.stages.get(n, [])]
    if sig:
        t = pd.concat([pd.read_csv(_stack_folder(outdir, plan, n) / "sigma.csv") for n in sig])
        g = t.groupby(C.N_NEIGHBORS, as_index=False)[[C.CELLS, C.DIVISIONS]].sum()
        conf = params.get("sigma", {}).get("confidence", 0.95)
        with np.errstate(invalid="ignore", divide="ignore"):
            g[C.FRACTION] = np.where(g[C.CELLS] > 0, g[C.DIVISIONS] / g[C.CELLS], np.nan)
        g[C.CI_LOW], g[C.CI_HIGH] = stats.wilson_interval(g[C.DIVISIONS], g[C.CELLS],
                                                          confidence=conf)
        intervals = {plan_stack.frame_interval for plan_stack in plan.stacks
                     if plan_stack.name in sig}
        if len(intervals) == 1 and None not in intervals:
            per_hour = 3600.0 / float(next(iter(intervals)))
            g["rate_per_hour"] = g[C.FRACTION] * per_hour
            g["rate_ci_low"] = g[C.CI_LOW] * per_hour
            g["rate_ci_high"] = g[C.CI_HIGH] * per_hour
        g["stacks"] = len(sig)
        write_csv(summary / "sigma.csv", g)
        write_json(summary / "sigma_fit.json",
                   _json_clean({**stats.fit_sigma(g, confidence=conf), "stacks": len(sig)}))
        written += ["sigma.csv", "sigma_fit.json"]
    an = [n for n in ok if (_stack_folder(outdir, plan, n) / "a_n.csv").is_file()
          and "a_n" in plan.stages.get(n, [])]
    if an:
        t = pd.concat([pd.read_csv(_stack_folder(outdir, plan, n) / "a_n.csv") for n in an])
        g = t.groupby(C.N_NEIGHBORS, as_index=False)[[C.CELLS, C.GAINS, C.LOSSES]].sum()
        conf = params.get("a_n", {}).get("confidence", 0.95)
        with np.errstate(invalid="ignore", divide="ignore"):
            g[C.A_PLUS] = np.where(g[C.CELLS] > 0, g[C.GAINS] / g[C.CELLS], np.nan)
            g[C.A_MINUS] = np.where(g[C.CELLS] > 0, g[C.LOSSES] / g[C.CELLS], np.nan)
        g["a_plus_ci_low"], g["a_plus_ci_high"] = stats.poisson_interval(
            g[C.GAINS], g[C.CELLS], confidence=conf)
        g["a_minus_ci_low"], g["a_minus_ci_high"] = stats.poisson_interval(
            g[C.LOSSES], g[C.CELLS], confidence=conf)
        g["stacks"] = len(an)
        write_csv(summary / "a_n.csv", g)
        written.append("a_n.csv")
    return written


def _model_classes(spec: dict, observed: pd.DataFrame | None) -> tuple[int, int]:
    if spec.get("classes") is not None:
        return tuple(int(c) for c in spec["classes"])
    lo, hi = 4, 9
    if observed is not None:
        present = observed.loc[observed[C.COUNT] > 0, C.N_NEIGHBORS]
        if len(present):
            lo, hi = min(lo, int(present.min())), max(hi, int(present.max()))
    return max(lo, 3), hi


def _run_models(outdir: Path, plan: Plan) -> list[str]:
    """Steady states of the scene's models, compared with (and fitted to) the pooled CEDH."""
    from segtopo import compare as CMP
    from segtopo import models as M

    spec = plan.scene.models
    summary = outdir / _SUMMARY
    (summary / "lambda_test.json").unlink(missing_ok=True)
    observed = pd.read_csv(summary / "cedh.csv") if (summary / "cedh.csv").is_file() else None
    lo, hi = _model_classes(spec, observed)
    obs = None
    if observed is not None:
        obs = observed[(observed[C.N_NEIGHBORS] >= lo) & (observed[C.N_NEIGHBORS] <= hi)]
        if int(obs[C.COUNT].sum()) == 0:
            obs = None
    rows, states, curves = [], [], {}
    for name in spec["names"]:
        fixed = dict(spec["params"].get(name, {}))
        res = M.solve(name, classes=(lo, hi), **fixed)
        p = np.asarray(res.p, float)
        label = name
        curves[label] = p
        row = {"model": label, "fitted": False, "parameter": None, "value": None,
               "ci_low": None, "ci_high": None, "success": bool(getattr(res, "success", True)),
               "params": json.dumps(_jsonable(fixed), sort_keys=True)}
        if obs is not None:
            cl, counts = CMP.observed_counts(obs, classes=(lo, hi))
            row.update(CMP.distances(counts, p, n_params=0))
        rows.append(row)
        if spec.get("fit") and obs is not None and CMP.FIT_PARAMETERS.get(name):
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore", RuntimeWarning)  # scipy's bounded Brent
                fit = CMP.fit_model(obs, name, classes=(lo, hi), params=fixed)
            label = f"{name} (fitted {fit['parameter']})"
            curves[label] = np.asarray(fit["p"], float)
            frow = {"model": label, "fitted": True, "parameter": fit["parameter"],
                    "value": fit["value"], "ci_low": fit["ci_low"], "ci_high": fit["ci_high"],
                    "success": True, "params": json.dumps(_jsonable(fixed), sort_keys=True)}
            frow.update({k: fit[k] for k in ("n", "l1", "kl", "chi2", "dof", "chi2_pvalue", "g",
                                            "g_pvalue", "loglik", "loglik_saturated")
                         if k in fit})
            rows.append(frow)
            if fit["parameter"] == "lambda" and (summary / "sigma_fit.json").is_file():
                with open(summary / "sigma_fit.json") as fh:
                    sfit = json.load(fh)
                if sfit.get("success") and sfit.get("lambda") is not None:
                    test = CMP.compare_lambda(fit, sfit)
                    write_json(summary / "lambda_test.json",
                               _json_clean({**test, "model": name}))
    classes = np.arange(lo, hi + 1)
    for label, p in curves.items():
        states.append(pd.DataFrame({"model": label, C.N_NEIGHBORS: classes, C.FRACTION: p}))
    table = pd.DataFrame(rows)
    if obs is not None:
        table["cells"] = int(observed["cells"].iloc[0]) if "cells" in observed.columns else \
            int(observed[C.COUNT].sum())
        table["cells_in_classes"] = int(obs[C.COUNT].sum())
    write_csv(summary / "model_states.csv", pd.concat(states, ignore_index=True))
    write_csv(summary / "models.csv", table)
    out = ["model_states.csv", "models.csv"]
    if obs is not None:
        comp = CMP.compare(obs, dict(curves), classes=(lo, hi))
        comp["cells"] = int(obs[C.COUNT].sum())
        write_csv(summary / "comparison.csv", comp)
        out.append("comparison.csv")
    if (summary / "lambda_test.json").is_file():
        out.append("lambda_test.json")
    return out


def _run_simulation(folder: Path, spec: dict, dpi: int) -> list[str]:
    """Run one vertex simulation into ``folder`` (the files of ``segtopo simulate``)."""
    from segtopo.vertex import experiments as VX
    from segtopo.vertex import tables as VT

    res = VX.run_experiment(spec["experiment"], params=dict(spec["params"]) or None,
                            **spec["options"])
    tables = VT.write_outputs(res, folder, pixel_size=spec["pixel_size"], frames=spec["frames"])
    fig_mod = _optional_module("segtopo.figures.vertex")
    if fig_mod is not None and hasattr(fig_mod, "plot_simulation"):
        save_figure(folder / "summary.png", fig_mod.plot_simulation(
            tables, title=f"vertex model: {spec['name']}"), dpi=dpi)
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")
                  if p.is_file() and _CACHE not in p.parts)


def _simulation_summary(outdir: Path, specs: list[dict]) -> list[str]:
    from segtopo.vertex import tables as VT

    rows = []
    for spec in specs:
        folder = outdir / "simulations" / spec["name"]
        with open(folder / "config.json") as fh:
            cfg = json.load(fh)
        with open(folder / "sigma_fit.json") as fh:
            fit = json.load(fh)
        cedh = pd.read_csv(folder / "cedh.csv")
        last = VT.cedh_last(cedh)
        final = cedh[cedh[C.FRAME] == cedh[C.FRAME].max()]
        rows.append({
            "simulation": spec["name"], "experiment": spec["experiment"],
            "success": cfg.get("success"), "message": cfg.get("message"),
            "cells": int(final["n_cells"].iloc[0]) if "n_cells" in final.columns else None,
            "interior_cells": int(final[C.COUNT].sum()),
            "divisions": len(pd.read_csv(folder / "divisions.csv")),
            "t1_events": len(pd.read_csv(folder / "t1_events.csv")),
            **{f"p{int(n)}": float(f) for n, f in last.items()},
            "l1_to_published": float(VT.l1_distance(last, VT.PUBLISHED_CEDH)),
            "lambda": fit.get("lambda"), "lambda_se": fit.get("lambda_se"),
        })
    write_csv(outdir / _SUMMARY / "simulation.csv", pd.DataFrame(rows))
    return ["simulation.csv"]


def _summary_figures(outdir: Path, plan: Plan, dpi: int) -> list[str]:
    summary = outdir / _SUMMARY
    out = []
    if stage_available("figures"):
        return out
    from segtopo.figures import images as FI

    if (summary / "cedh.csv").is_file():
        cedh = pd.read_csv(summary / "cedh.csv")
        models = None
        if (summary / "model_states.csv").is_file():
            st = pd.read_csv(summary / "model_states.csv")
            models = {m: g for m, g in st.groupby("model", sort=False)}
        fig = FI.plot_cedh(_for_plot(cedh.assign(**{C.FRAME: -1})),
                           label=f"{plan.scene.name} pooled", models=models)
        save_figure(summary / "cedh.png", fig, dpi=dpi)
        out.append("cedh.png")
    FM = _optional_module("segtopo.figures.models")
    if (not (summary / "cedh.csv").is_file() and (summary / "model_states.csv").is_file()
            and FM is not None and hasattr(FM, "plot_cedh_models")):
        st = pd.read_csv(summary / "model_states.csv")
        wide = st.pivot(index=C.N_NEIGHBORS, columns="model", values=C.FRACTION)
        wide = wide[list(dict.fromkeys(st["model"]))].reset_index()
        wide.columns.name = None
        save_figure(summary / "models.png", FM.plot_cedh_models(
            wide, title=f"{plan.scene.name}: model steady states"), dpi=dpi)
        out.append("models.png")
    return out + _tracking_figures(summary, dpi)


def _run_batch_stage(outdir: Path, stage: str, key: str, func, folder: Path | None = None
                     ) -> dict:
    folder = outdir / _SUMMARY if folder is None else folder
    rec = _valid_record(folder, stage, key)
    if rec is not None:
        return {"cached": True, "seconds": 0.0, "computed_seconds": rec.get("seconds"),
                "key": key}
    _drop_record(folder, stage)
    t0 = time.perf_counter()
    outputs = func()
    dt = time.perf_counter() - t0
    _write_record(folder, stage, key, outputs, dt)
    return {"cached": False, "seconds": round(dt, 4), "computed_seconds": round(dt, 4),
            "key": key}


# ======================================================================================
# executing a batch
# ======================================================================================


def available_workers() -> int:
    """Number of cores this process may run on (``os.sched_getaffinity``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


@dataclasses.dataclass
class BatchResult:
    """What :func:`run_batch` did.

    Attributes
    ----------
    outdir : Path
    manifest : dict
        The content of ``manifest.json``.
    failed : list of str
        Names of the stacks that failed.
    exit_code : int
        0 when every stack succeeded, 1 when some failed.
    report : Path or None
    """

    outdir: Path
    manifest: dict
    failed: list
    exit_code: int
    report: Path | None = None


class _Progress:
    """A progress bar with ETA on stderr (tqdm on a terminal, one line per stack otherwise)."""

    def __init__(self, total: int, enabled: bool | None):
        self.total, self.done, self.t0 = total, 0, time.perf_counter()
        stream = sys.stderr
        self.enabled = bool(enabled) if enabled is not None else stream.isatty()
        self.bar = None
        if self.enabled and total and stream.isatty():
            try:
                from tqdm import tqdm

                tqdm.monitor_interval = 0
                import shutil

                cols = shutil.get_terminal_size((100, 20)).columns or 100
                self.bar = tqdm(total=total, unit="stack", file=stream, ncols=min(cols, 120),
                                desc="segtopo run")
            except ModuleNotFoundError:  # pragma: no cover
                self.bar = None

    def update(self, result: dict):
        self.done += 1
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.set_postfix_str(f"{result['stack']} {result['status']}", refresh=False)
            self.bar.update(1)
            return
        el = time.perf_counter() - self.t0
        eta = el / self.done * (self.total - self.done)
        print(f"[{self.done}/{self.total}] {result['stack']}: {result['status']} "
              f"({result['seconds']:.1f} s; elapsed {el:.0f} s, ETA {eta:.0f} s)",
              file=sys.stderr, flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()


_LOCK_WAIT = 20.0
"""Seconds a run waits for another run (or a killed run's workers) to leave its folder."""


@contextlib.contextmanager
def _locked(outdir: Path, *, wait: float | None = None):
    """Hold the output folder for this run.

    Waits up to ``wait`` seconds for a run still writing there (or the worker processes of a
    killed run, which exit within a fraction of a second) before giving up.
    """
    import fcntl

    outdir.mkdir(parents=True, exist_ok=True)
    deadline = time.monotonic() + (_LOCK_WAIT if wait is None else wait)

    def acquire(handle):
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return
            except OSError:
                if time.monotonic() > deadline:
                    raise InputError(
                        f"{outdir}: another segtopo run is writing to this folder; wait for "
                        "it to finish or choose another -o folder") from None
                time.sleep(0.05)

    with open(outdir / _LOCK, "w") as fh:
        acquire(fh)
        # only waited for: the workers of this run take it shared
        with open(outdir / _WORKERS_LOCK, "a") as workers:
            acquire(workers)
        yield


def _remove_partial_files(outdir: Path) -> int:
    """Delete the temporary files an interrupted run left behind (``.<name>.*.tmp``)."""
    n = 0
    for p in outdir.rglob(".*.tmp"):
        with contextlib.suppress(OSError):
            p.unlink()
            n += 1
    return n


_PRELOAD = ("segtopo.pipeline", "segtopo.io", "segtopo.segment", "segtopo.topology",
            "segtopo.stats", "segtopo.track", "segtopo.lineage", "segtopo.figures.images",
            "segtopo.figures.tracking", "matplotlib.backends.backend_agg")
"""Modules the fork server imports once (missing ones are skipped)."""


def _worker_context():
    import multiprocessing

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(_PRELOAD))
    return ctx


def start_workers() -> None:
    """Start the fork server of the local worker processes now, in the background.

    Optional: :func:`run_batch` starts it when needed. Calling this first lets it import the
    stage modules while this process reads the scene and plans the batch.
    """
    from multiprocessing import forkserver

    _worker_context()
    with _main_module_hidden():
        forkserver.ensure_running()


@contextlib.contextmanager
def _main_module_hidden():
    """Keep worker processes from re-running ``__main__`` when it is not a real file.

    Workers only unpickle ``segtopo.pipeline._run_stack``; a main module read from stdin
    or typed at a prompt cannot be re-imported by them, so it is not offered.
    """
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if main is None or path is None or os.path.isfile(path):
        yield
        return
    del main.__file__
    try:
        yield
    finally:
        main.__file__ = path


def _execute(jobs: list[dict], *, workers: int, scheduler: str | None,
             on_result: Callable[[dict], None]) -> str:
    """Run the stack jobs; call ``on_result`` for each as it finishes. Return a description."""
    if scheduler:
        try:
            from distributed import Client, as_completed
        except ModuleNotFoundError:
            raise InputError("--scheduler needs dask.distributed: pip install "
                             "'segtopo[dask]'") from None
        try:
            client = Client(scheduler, set_as_default=False, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"--scheduler {scheduler}: cannot connect ({exc}); check the "
                             "address (e.g. tcp://host:8786) and that the scheduler runs") from None
        try:
            futures = client.map(_run_stack, jobs, pure=False)
            for fut in as_completed(futures, loop=client.loop):
                on_result(fut.result())
        finally:
            client.close()
        return f"dask.distributed scheduler {scheduler}"
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            on_result(_run_stack(job))
        return "in-process (1 worker)"
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    # Workers start from a fork server, never by forking this process: a forked child of a
    # process whose native thread pools (OpenCV's) have run can deadlock, and this process
    # cannot tell whether they have. The server imports the stage modules once (before any
    # thread pool exists), so workers start with them loaded instead of each importing them.
    ctx = _worker_context()
    n = min(workers, len(jobs))

    def broken(job, exc):
        return {"stack": job["stack"]["name"], "status": "failed",
                "error": f"worker process died ({exc})", "inputs": {}, "stages": {},
                "keys": {}, "seconds": 0.0, "kind": job["stack"]["kind"],
                "n_frames": job["stack"]["n_frames"]}

    lock = os.fspath(Path(jobs[0]["outdir"]) / _WORKERS_LOCK)
    with _main_module_hidden(), ProcessPoolExecutor(
            max_workers=n, mp_context=ctx, initializer=_worker_init,
            initargs=(os.getpid(), lock)) as ex:
        futures = {}
        for job in jobs:
            try:
                futures[ex.submit(_run_stack, job)] = job
            except BrokenProcessPool as exc:
                on_result(broken(job, exc))
        for fut in as_completed(futures):
            try:
                res = fut.result()
            except BrokenProcessPool as exc:
                res = broken(futures[fut], exc)
            on_result(res)
    return f"local processes ({n} workers)"


def _versions() -> dict:
    from importlib import metadata

    out = {}
    for dist in ("numpy", "scipy", "scikit-image", "opencv-python-headless", "networkx",
                 "pandas", "tifffile", "matplotlib", "laptrack", "dask", "distributed"):
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[dist] = metadata.version(dist)
    return out


def run_batch(scene, outdir, *, workers: int | None = None, scheduler: str | None = None,
              progress: bool | None = None, log: Callable[[str], None] | None = None,
              report: bool = True) -> BatchResult:
    """Run a scene: every needed stage of every stack, then the batch stages and the report.

    Parameters
    ----------
    scene : Scene or str or Path
        A scene, or the path of a scene file.
    outdir : str or Path
        Output folder (created); finished work found there is reused.
    workers : int, optional
        Local worker processes; default :func:`available_workers`. 1 runs in this process.
    scheduler : str, optional
        Address of a dask.distributed scheduler; the stacks run there instead.
    progress : bool, optional
        Show a progress bar with ETA on stderr (default: when stderr is a terminal).
    log : callable, optional
        Receives the plan and the terminal summary as text (e.g. ``print``).
    report : bool
        Write ``report.html``.

    Returns
    -------
    BatchResult

    Raises
    ------
    InputError
        A bad scene, contradictory options, or an output folder in use by another run.
    """
    plan = scene if isinstance(scene, Plan) else plan_batch(scene)
    scene = plan.scene
    if workers is not None and scheduler:
        raise InputError("give either --workers (local processes) or --scheduler (a dask "
                         "cluster), not both")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise InputError(f"--workers must be an integer >= 1, got {workers!r}")
    workers = available_workers() if workers is None else workers
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise InputError(f"{outdir}: exists and is not a folder; choose another -o folder")
    if log:
        log(describe_plan(plan))
    t0 = time.perf_counter()
    with _locked(outdir):
        _remove_partial_files(outdir)
        params = {k: _jsonable(dataclasses.asdict(v)) for k, v in scene.params.items()}
        jobs = []
        for s in sorted(plan.stacks, key=lambda s: (-s.n_frames * s.shape[0] * s.shape[1],
                                                    _natural(s.name))):
            jobs.append({"stack": dataclasses.asdict(s), "outdir": os.fspath(outdir.resolve()),
                         "folder": os.fspath(_stack_folder(outdir, plan, s.name).resolve()),
                         "stages": plan.stages[s.name],
                         "params": {st: _job_params(st, params) for st in plan.stages[s.name]},
                         "version": __version__})
        results: dict[str, dict] = {}
        manifest = {
            "segtopo_version": __version__,
            "python": sys.version.split()[0],
            "dependencies": _versions(),
            "scene": scene.resolved(),
            "scene_text": scene.text,
            "outdir": os.fspath(outdir.resolve()),
            "scheduler": None,
            "plan": {"stages": plan.stages, "batch_stages": plan.batch_stages,
                     "skipped": [list(x) for x in plan.skipped]},
            "stacks": {},
            "summary": {},
            "status": "running",
        }
        bar = _Progress(len(jobs), progress)

        def on_result(res):
            results[res["stack"]] = res
            bar.update(res)
            manifest["stacks"] = {k: results[k] for k in sorted(results, key=_natural)}
            write_json(outdir / "manifest.json", manifest)

        try:
            manifest["scheduler"] = _execute(jobs, workers=workers, scheduler=scheduler,
                                             on_result=on_result)
        finally:
            bar.close()
        ok = [s.name for s in plan.stacks if results.get(s.name, {}).get("status") == "ok"]
        failed = [s.name for s in plan.stacks if s.name not in ok]
        summary: dict[str, dict] = {}
        upstream = [(n, results[n]["keys"]) for n in ok]
        pool_key = None
        if "pool" in plan.batch_stages and ok:
            pool_key = _key("pool", {k: params.get(k, {}) for k in ("cedh", "sigma", "a_n")},
                            __version__, upstream, plan.flat)
            summary["pool"] = _run_batch_stage(outdir, "pool", pool_key,
                                               lambda: _pool(outdir, plan, ok, params))
        models_key = None
        if "models" in plan.batch_stages:
            models_key = _key("models", scene.models, __version__, pool_key)
            summary["models"] = _run_batch_stage(outdir, "models", models_key,
                                                 lambda: _run_models(outdir, plan))
        if "simulate" in plan.batch_stages:
            dpi = int(params.get("figures", {}).get("dpi", 120))
            sim_keys = []
            for spec in scene.simulate:
                folder = outdir / "simulations" / spec["name"]
                k = _key("simulate", spec, __version__, dpi)
                sim_keys.append(k)
                summary[f"simulate:{spec['name']}"] = _run_batch_stage(
                    outdir, "simulate", k, lambda f=folder, sp=spec: _run_simulation(f, sp, dpi),
                    folder=folder)
            summary["simulate"] = _run_batch_stage(
                outdir, "simulation_summary", _key("simulation_summary", sim_keys, __version__),
                lambda: _simulation_summary(outdir, scene.simulate))
        if (pool_key or models_key) and "figures" not in scene.skip:
            dpi = int(params.get("figures", {}).get("dpi", 120))
            fig_key = _key("summary_figures", dpi, __version__, pool_key, models_key,
                           scene.name)
            summary["figures"] = _run_batch_stage(
                outdir, "figures", fig_key, lambda: _summary_figures(outdir, plan, dpi))
        manifest["summary"] = summary
        manifest["stacks"] = {k: results[k] for k in sorted(results, key=_natural)}
        manifest["n_stacks"] = len(plan.stacks)
        manifest["failed"] = failed
        manifest["seconds"] = round(time.perf_counter() - t0, 3)
        manifest["status"] = "finished" if not failed else "finished with failures"
        manifest["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        write_json(outdir / "manifest.json", manifest)
        report_path = None
        if report:
            from segtopo import report as R

            report_path = R.write_report(outdir, manifest)
        if log:
            from segtopo import report as R

            log(R.terminal_summary(outdir, manifest))
    return BatchResult(outdir=outdir, manifest=manifest, failed=failed,
                       exit_code=1 if failed else 0, report=report_path)
