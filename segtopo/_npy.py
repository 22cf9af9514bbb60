"""NumPy ``.npy`` label files, and Cellpose's ``*_seg.npy`` (the masks its GUI saves).

A plain ``.npy`` holds one array and is read with ``allow_pickle=False``. Cellpose saves a
dictionary (``masks``, ``outlines``, ``flows``, ``diameter``, ...) as a pickled object
array; pickle can run any code a file names, so it is unpickled here with a loader that
builds numpy arrays, dtypes and scalars and refuses everything else. Only ``masks`` is
used: one integer per cell, 0 = background, which is what segtopo calls a label image.

Imports: ``segtopo._validate`` only.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from segtopo._validate import InputError

_NUMPY_NAMES = {
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
}


class _NumpyOnly(pickle.Unpickler):
    """Unpickler that builds numpy arrays, dtypes and scalars and nothing else."""

    def find_class(self, module, name):
        if (module, name) in _NUMPY_NAMES:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"{module}.{name}")


def _pickled(path: Path):
    """The object of an ``.npy`` holding a pickled object array (numpy objects only)."""
    with open(path, "rb") as fh:
        version = np.lib.format.read_magic(fh)
        read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                       else np.lib.format.read_array_header_2_0)
        _, _, dtype = read_header(fh)
        if not dtype.hasobject:
            raise InputError(f"{path}: not a readable .npy file; re-save it with numpy.save")
        try:
            obj = _NumpyOnly(fh).load()
        except pickle.UnpicklingError as exc:
            raise InputError(
                f"{path}: holds Python objects other than numpy arrays ({exc}), which segtopo "
                "does not unpickle; save the masks alone (numpy.save or a TIFF)"
            ) from None
        except Exception as exc:
            raise InputError(f"{path}: not a readable .npy file ({type(exc).__name__}: "
                             f"{exc}); check that the file is complete") from None
    return obj.item() if isinstance(obj, np.ndarray) and obj.shape == () else obj


def read_npy(path) -> np.ndarray:
    """Read a ``.npy`` image, or the ``masks`` of a Cellpose ``*_seg.npy`` file.

    A plain array is memory-mapped, so that a long stack is read frame by frame.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    ndarray
        The array as stored (a Cellpose file's masks: (Y, X), or (Z, Y, X) for 3-D).

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> d = tempfile.mkdtemp()
    >>> masks = np.array([[1, 1, 2], [1, 2, 2]], np.uint16)
    >>> np.save(os.path.join(d, "img_seg.npy"), {"masks": masks, "diameter": 30.0})
    >>> read_npy(os.path.join(d, "img_seg.npy")).tolist()
    [[1, 1, 2], [1, 2, 2]]
    """
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False, mmap_mode="r")
    except ValueError as exc:
        if "allow_pickle" not in str(exc) and "Python objects" not in str(exc):
            raise InputError(f"{path}: not a readable .npy file ({exc}); check that the file "
                             "is complete") from None
        data = _pickled(path)
    except (OSError, EOFError) as exc:
        raise InputError(f"{path}: not a readable .npy file ({type(exc).__name__}: {exc}); "
                         "check that the file is complete") from None
    if isinstance(data, dict):
        if "masks" not in data:
            raise InputError(
                f"{path}: a saved dictionary without 'masks' (keys: "
                f"{', '.join(map(str, list(data)[:8]))}); segtopo reads the masks of a "
                "Cellpose _seg.npy file"
            )
        data = data["masks"]
    if not isinstance(data, np.ndarray) or data.dtype == object:
        raise InputError(f"{path}: holds no image array; save the image or label array "
                         "with numpy.save")
    return data


def npy_axes(data: np.ndarray, axes: str | None, path) -> tuple[str, bool]:
    """Axes of a ``.npy`` array and whether they were guessed: (Y, X), (T, Y, X) or given."""
    if axes:
        ax = axes.upper()
        if len(ax) != data.ndim:
            raise InputError(f"{path}: --axes {axes!r} has {len(ax)} letters for an array of "
                             f"{data.ndim} dimensions {data.shape}")
        return ax, False
    if data.ndim == 2:
        return "YX", False
    if data.ndim == 3:
        return "TYX", True
    raise InputError(f"{path}: cannot tell the axes of an array of shape {data.shape}; give "
                     "them with axes= / --axes, e.g. TZYX")
