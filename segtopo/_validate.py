"""Input checks at the public edge of segtopo.

Every user error raises :class:`InputError` (a ``ValueError``) with a one-line
message that names the argument or file, shows the offending value and says
how to fix it. The command line turns it into ``segtopo: error: ...`` and exit
code 2, without a traceback.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # numpy is imported where it is used: --help must not load it
    import numpy as np


class InputError(ValueError):
    """A user error: bad file, bad array, bad option. The message is one line."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


def where(name: str | os.PathLike | None) -> str:
    """Return ``"<name>: "`` for prefixing messages, or ``""`` when unnamed."""
    return f"{os.fspath(name)}: " if name is not None else ""


def check_choice(value, choices: Iterable, *, name: str):
    """Raise InputError unless ``value`` is one of ``choices`` (listed in the message)."""
    choices = list(choices)
    if value not in choices:
        valid = ", ".join(repr(c) for c in choices)
        raise InputError(f"unknown {name} {value!r}; valid values are: {valid}")
    return value


def check_unknown_keys(given: Iterable[str], valid: Iterable[str], *, where_: str) -> None:
    """Raise InputError naming every key of ``given`` that is not in ``valid``."""
    valid = list(valid)
    unknown = [k for k in given if k not in valid]
    if unknown:
        raise InputError(
            f"{where_}: unknown key(s) {', '.join(map(repr, unknown))}; "
            f"valid keys are: {', '.join(valid)}"
        )


def check_vertex_table(vertices) -> None:
    """Raise InputError unless ``vertices`` has the columns of a vertex-decision table."""
    from segtopo._columns import VERTEX_COLUMNS

    missing = [c for c in VERTEX_COLUMNS if c not in vertices.columns]
    if missing:
        raise InputError(f"vertex decisions lack the columns {missing}; expected "
                         f"{list(VERTEX_COLUMNS)} (segment(..., return_vertices=True))")


def check_positive(value, *, name: str, allow_zero: bool = False) -> float:
    """Return ``value`` as float, raising InputError unless it is finite and > 0 (>= 0)."""
    import numpy as np

    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    ok = np.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise InputError(f"{name} must be a finite number {bound}, got {value!r}")
    return v


def check_image(image, *, ndim=(2,), name: str = "image", source=None) -> np.ndarray:
    """Return ``image`` as an ndarray, checking its number of dimensions and dtype."""
    import numpy as np

    arr = np.asarray(image)
    ndims = (ndim,) if isinstance(ndim, int) else tuple(ndim)
    if arr.ndim not in ndims:
        want = " or ".join(f"{d}D" for d in ndims)
        raise InputError(
            f"{where(source)}{name} must be {want}, got shape {arr.shape}; "
            "pass a single frame, or use the stack functions / --axes for stacks"
        )
    if arr.size == 0:
        raise InputError(f"{where(source)}{name} is empty (shape {arr.shape})")
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise InputError(f"{where(source)}{name} must be numeric, got dtype {arr.dtype}")
    return arr


def check_labels(labels, *, ndim=(2,), name: str = "labels", source=None) -> np.ndarray:
    """Return ``labels`` as an integer ndarray; float or negative labels are errors."""
    import numpy as np

    arr = check_image(labels, ndim=ndim, name=name, source=source)
    if arr.dtype == bool:
        raise InputError(
            f"{where(source)}{name} is a boolean mask, not a label image; "
            "label it first (e.g. skimage.measure.label) or pass it as a membrane image"
        )
    if not np.issubdtype(arr.dtype, np.integer):
        if np.issubdtype(arr.dtype, np.floating) and np.all(np.isfinite(arr)) and np.all(
            arr == np.round(arr)
        ):
            hint = "it holds whole numbers: convert it with labels.astype(int)"
        else:
            hint = "label images hold one integer per cell (0 = background)"
        raise InputError(f"{where(source)}{name} has non-integer dtype {arr.dtype}; {hint}")
    if np.issubdtype(arr.dtype, np.signedinteger) and arr.min() < 0:
        raise InputError(
            f"{where(source)}{name} has negative values (min {arr.min()}); "
            "labels must be >= 0 with 0 as background"
        )
    return arr


def check_same_shape(a: np.ndarray, b: np.ndarray, *, name_a: str, name_b: str, source=None):
    """Raise InputError unless two arrays have the same shape."""
    import numpy as np

    if np.shape(a) != np.shape(b):
        raise InputError(
            f"{where(source)}{name_b} has shape {np.shape(b)} but {name_a} has shape "
            f"{np.shape(a)}; they must cover the same pixels"
        )


def check_probability_vector(p, *, name: str = "p", normalise: bool = False) -> np.ndarray:
    """Return ``p`` as a 1-D float array of non-negative entries summing to 1."""
    import numpy as np

    arr = np.asarray(p, dtype=float)
    if arr.ndim != 1 or arr.size == 0:
        raise InputError(f"{name} must be a non-empty 1-D sequence, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} has NaN or infinite entries: {arr.tolist()}")
    if np.any(arr < 0):
        raise InputError(f"{name} has negative entries: {arr.tolist()}")
    total = arr.sum()
    if total <= 0:
        raise InputError(f"{name} is all zeros; give at least one positive entry")
    if abs(total - 1.0) > 1e-9:
        if not normalise:
            raise InputError(
                f"{name} sums to {total:.12g}, not 1; fix the values or ask for "
                "normalisation (normalise=True, --normalise on the command line)"
            )
        arr = arr / total
    return arr


def check_not_input(outputs, inputs, *, where_: str | None = None) -> None:
    """Raise InputError when an output would overwrite an input.

    An output path equal to an input (after resolving links and ``..``), or an output
    folder holding an input anywhere below it, is refused before anything is written.

    Parameters
    ----------
    outputs : iterable of path or None
        Files or folders to be written (``None`` entries are skipped).
    inputs : iterable of path or None
        Files or folders read.

    Examples
    --------
    >>> check_not_input(["out/cells.csv"], ["raw.tif"])
    >>> check_not_input(["raw.tif"], ["./raw.tif"])  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    segtopo._validate.InputError: raw.tif: is also an input (./raw.tif); ...
    """
    real = []
    for i in inputs:
        if i is not None:
            real.append((os.fspath(i), os.path.realpath(i)))
    for out in outputs:
        if out is None:
            continue
        o = os.path.realpath(out)
        for name, r in real:
            same = r == o or (os.path.exists(o) and os.path.exists(r) and os.path.samefile(o, r))
            if same:
                raise InputError(f"{where(where_)}{os.fspath(out)}: is also an input ({name}); it "
                                 "would be overwritten: choose another output name")
            if r.startswith(o.rstrip(os.sep) + os.sep):
                raise InputError(f"{where(where_)}{os.fspath(out)}: this output folder holds the "
                                 f"input {name}, which could be overwritten: write the outputs "
                                 "to another folder")
