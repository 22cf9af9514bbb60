"""Scene files: TOML -> a validated :class:`Scene`.

Inputs, stage parameters, models and simulations, with one-line errors that name the
file, the line and the fix.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import os
import re
import tomllib
import typing
from pathlib import Path

import numpy as np

from segtopo._validate import InputError
from segtopo.pipeline.stages import (
    _SECTIONS,
    _SKIPPABLE,
    STAGES,
    _coerce,
    _example,
    _Mismatch,
    _type_name,
    stage_available,
    stage_params,
)

INPUT_KINDS = ("auto", "raw", "labels", "tissue_analyzer", "ctc")
"""Values of ``kind`` in an ``[[inputs]]`` table."""

_TOP_KEYS = ("scene", "inputs")
_SCENE_KEYS = ("name", "description", "skip")
_GLOB_CHARS = re.compile(r"[*?\[]")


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
                   segment: dict | None = None, topology: dict | None = None) -> Scene:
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
    topology : dict, optional
        Keyword arguments of :func:`segtopo.topology.cell_table` (e.g. ``background``).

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
        given = {"segment": segment, "topology": topology}.get(stage) or {}
        params[stage] = _build_params(stage_params(stage), dict(given), st, stage)
    name = p.name[: -len(".ome.zarr")] if p.name.lower().endswith(".ome.zarr") else p.stem
    return Scene(name=name or p.name, source=None, root=p.resolve().parent, inputs=(spec,),
                 params=params, text="", description=f"segtopo run {p}")


def _safe_name(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", s).strip("._") or "stack"
