"""The stage registry: what each stage runs, reads and writes, and its parameters.

The parameters of a stage are the keyword arguments of its function; :func:`stage_params`
builds one frozen dataclass per stage from that signature.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import inspect
import json
import types
import typing

import numpy as np
import pandas as pd

from segtopo._validate import InputError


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
                  ("image", "seeds", "mask", "correction", "return_vertices"), (),
                  "membrane images -> labels (seeded watershed)"),
        StageInfo("labels", "segtopo.io", "iter_label_frames", ("path", "axes", "background"),
                  (), "label images / Tissue Analyzer skeletons read as they are"),
        StageInfo("topology", "segtopo.topology", "cell_table",
                  ("labels", "mask", "pixel_size", "frame", "pairs", "vertices"), ("labels",),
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
        StageInfo("figures", "segtopo.pipeline.stages", "_figure_options", (),
                  ("labels", "topology", "cedh", "sigma", "a_n"),
                  "polygon-class overlay, CEDH, sigma_n and a_n figures"),
        StageInfo("pool", "segtopo.pipeline.stages", "_pool_options", (), (),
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
    if name == "figures":  # the per-stack figures are drawn with Pillow (figures.overlay,
        # figures.raster): matplotlib, 0.4 s to import, is not needed to run them
        if importlib.util.find_spec("segtopo.figures.overlay") is None:
            return "segtopo.figures.overlay is not part of this segtopo yet"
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
