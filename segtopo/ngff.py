"""OME-Zarr (NGFF) images and labels: read lazily frame by frame, write labels streamed.

An OME-Zarr store is a folder (``movie.ome.zarr``) holding a multiscale image: its
``multiscales`` metadata names the axes (``t``, ``c``, ``z``, ``y``, ``x``, with types and
units) and, per resolution level, the scale of each axis. segtopo reads the full-resolution
level (the first dataset) one time point at a time -- one chunk of time points at a time
when a chunk holds several -- so a long movie never sits in memory, and takes the pixel size
(microns) and the frame interval (seconds) from the scales and units. Z-stacks are reduced
to a surface image per frame and a channel is chosen, exactly as for TIFF
(:func:`segtopo.io.iter_frames`).

Both layouts of the specification are read: NGFF 0.4 (Zarr format 2, ``.zattrs``) and
NGFF 0.5 (Zarr format 3, ``zarr.json`` with the metadata under ``"ome"``), plus the
``bioformats2raw`` layout (the image in the series group ``0``). Labels are written as an
NGFF 0.4 *label image* (a multiscale image with ``image-label`` metadata, ``t, y, x`` axes,
chunks of one frame), which napari (napari-ome-zarr), Fiji's N5/Zarr readers and ome-zarr
read; when the raw movie was itself an OME-Zarr, the labels name it as their
``source.image``, so a viewer opening the labels finds the image beside them.

Reading and writing use the ``zarr`` package (the ``zarr`` extra: ``pip install
'segtopo[zarr]'``); both its major versions (2 and 3) are supported.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from segtopo._validate import InputError, check_choice, check_labels

__all__ = ["is_zarr", "image_info", "iter_frames", "iter_label_frames", "write_labels",
           "write_image"]

_SUFFIXES = (".zarr",)
_MARKERS = (".zgroup", ".zattrs", ".zarray", "zarr.json")
_AXIS_LETTER = {"t": "T", "c": "C", "z": "Z", "y": "Y", "x": "X"}
_TO_MICRON = {"angstrom": 1e-4, "nanometer": 1e-3, "micrometer": 1.0, "micron": 1.0,
              "millimeter": 1e3, "centimeter": 1e4, "meter": 1e6}
_TO_SECOND = {"nanosecond": 1e-9, "microsecond": 1e-6, "millisecond": 1e-3, "second": 1.0,
              "minute": 60.0, "hour": 3600.0, "day": 86400.0}
_FORMAT = "0.4"  # the NGFF version written (Zarr format 2: read by the most tools)


def is_zarr(path) -> bool:
    """True when ``path`` is a Zarr store (a folder named ``*.zarr`` or holding Zarr metadata).

    Examples
    --------
    >>> is_zarr("movie.tif")
    False
    """
    p = Path(path)
    if p.name.lower().endswith(_SUFFIXES):
        return True
    return p.is_dir() and any((p / m).is_file() for m in _MARKERS)


def _zarr():
    try:
        import zarr
    except ModuleNotFoundError:
        raise InputError("reading or writing OME-Zarr needs the zarr package: pip install "
                         "'segtopo[zarr]'") from None
    return zarr


def _zarr_major() -> int:
    return int(_zarr().__version__.split(".")[0])


def _ome_attrs(group) -> dict:
    """The NGFF metadata of a group (0.5 keeps it under ``"ome"``, 0.4 at the top)."""
    attrs = dict(group.attrs)
    ome = attrs.get("ome")
    return dict(ome) if isinstance(ome, dict) else attrs


class _Image:
    """The full-resolution array of an OME-Zarr image and what its metadata says."""

    def __init__(self, path, *, axes: str | None = None):
        zarr = _zarr()
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputError(f"{self.path}: no such OME-Zarr store (folder); check the path")
        try:
            group = zarr.open_group(os.fspath(self.path), mode="r")
        except Exception as exc:  # zarr raises several types for a folder that is no group
            raise InputError(f"{self.path}: not a readable Zarr group ({type(exc).__name__}: "
                             f"{exc}); give an OME-Zarr image store") from None
        meta = _ome_attrs(group)
        if "multiscales" not in meta and "bioformats2raw.layout" in meta and "0" in group:
            group = group["0"]  # bioformats2raw: one image per series group
            meta = _ome_attrs(group)
        ms = meta.get("multiscales")
        if not isinstance(ms, list) or not ms or not ms[0].get("datasets"):
            raise InputError(f"{self.path}: is a Zarr store without an OME-Zarr multiscale "
                             "image (no 'multiscales' metadata); write the movie as OME-Zarr "
                             "(NGFF), e.g. with ome-zarr's write_image, or give a TIFF")
        ms = ms[0]
        self.is_label = "image-label" in meta
        level = ms["datasets"][0]
        try:
            self.array = group[level["path"]]
        except (KeyError, TypeError):
            raise InputError(f"{self.path}: its multiscale image names dataset "
                             f"{level.get('path')!r}, which the store does not hold; "
                             "re-export the store") from None
        shape = tuple(int(s) for s in self.array.shape)
        names = ms.get("axes")
        if axes is not None:
            axes = axes.upper()
            if len(axes) != len(shape) or not set(axes) <= set("TZCYX") or \
                    len(set(axes)) != len(axes):
                raise InputError(f"{self.path}: axes {axes!r} do not fit the data of shape "
                                 f"{shape}; give one letter per dimension from T, Z, C, Y, X")
            letters = axes
        else:
            letters = self._map_axes(names, shape)
        if letters[-2:] != "YX":
            raise InputError(f"{self.path}: axes {letters!r} do not end with the image plane "
                             "(y, x); NGFF stores them last: re-export the store")
        if "T" in letters and letters.index("T") != 0:
            raise InputError(f"{self.path}: time is not the first axis ({letters!r}); NGFF "
                             "stores t first: re-export the store")
        self.axes, self.shape = letters, shape
        self.dtype = np.dtype(self.array.dtype)
        self.n_frames = shape[0] if letters[0] == "T" else 1
        scale = np.ones(len(shape))
        for tr in (*level.get("coordinateTransformations", ()),
                   *ms.get("coordinateTransformations", ())):
            if tr.get("type") == "scale" and len(tr.get("scale", ())) == len(shape):
                scale = scale * np.asarray(tr["scale"], float)
        units = [a.get("unit") if isinstance(a, dict) else None for a in (names or ())]
        units += [None] * (len(shape) - len(units))
        self.pixel_size = self._physical(scale, units, "X", _TO_MICRON)
        self.frame_interval = self._physical(scale, units, "T", _TO_SECOND)

    def _map_axes(self, names, shape) -> str:
        if names is None:  # NGFF 0.1 / 0.2 had no axes: always 5D t, c, z, y, x
            if len(shape) == 5:
                return "TCZYX"
            raise InputError(f"{self.path}: its multiscale image has no axes metadata and "
                             f"{len(shape)} dimensions; give the axes (--axes, e.g. TYX)")
        letters = []
        for a in names:
            name = a.get("name") if isinstance(a, dict) else a
            letter = _AXIS_LETTER.get(str(name).lower())
            if letter is None or letter in letters:
                kind = f" (type {a.get('type')!r})" if isinstance(a, dict) and a.get("type") \
                    else ""
                raise InputError(f"{self.path}: cannot map axis {name!r}{kind} onto t, c, z, "
                                 "y, x; give the axes (--axes, e.g. TYX, or axes = in the "
                                 "scene)")
            letters.append(letter)
        if len(letters) != len(shape):
            raise InputError(f"{self.path}: its axes metadata names {len(letters)} axes but the "
                             f"data has {len(shape)} dimensions; re-export the store")
        return "".join(letters)

    def _physical(self, scale, units, letter, table):
        if letter not in self.axes:
            return None
        i = self.axes.index(letter)
        factor = table.get(str(units[i]).lower()) if units[i] else None
        value = float(scale[i]) * factor if factor else None
        return value if value and value > 0 else None

    def blocks(self, start: int = 0, stop: int | None = None) -> Iterator[np.ndarray]:
        """Blocks of whole frames ``start`` .. ``stop - 1`` (along T), a chunk at a time."""
        if self.axes[0] != "T":
            yield self.array[...][None]
            return
        stop = self.n_frames if stop is None else min(stop, self.n_frames)
        chunks = getattr(self.array, "chunks", None) or (1,)
        step = max(1, int(chunks[0]))
        t = start
        while t < stop:
            t1 = min((t // step + 1) * step, stop)  # to the end of t's chunk
            try:
                yield np.asarray(self.array[t:t1])
            except Exception as exc:
                raise InputError(f"{self.path}: frames {t}-{t1 - 1} cannot be read "
                                 f"({type(exc).__name__}: {exc}); the store may be incomplete: "
                                 "re-export it") from None
            t = t1


def image_info(path, *, axes: str | None = None):
    """Describe an OME-Zarr image from its metadata, without reading pixels.

    Parameters
    ----------
    path : str or Path
        The store (folder).
    axes : str, optional
        Override of the axes, one letter per dimension from ``TZCYX``.

    Returns
    -------
    segtopo.io.ImageInfo
        Axes as letters (``"TCZYX"``, ...), the shape and dtype of the full-resolution
        level, the number of frames, the pixel size in microns and the frame interval in
        seconds (None when the metadata gives no unit).
    """
    from segtopo.io import ImageInfo

    img = _Image(path, axes=axes)
    return ImageInfo(img.path, img.axes, img.shape, img.dtype, int(img.n_frames),
                     img.pixel_size, img.frame_interval)


def iter_frames(path, *, axes: str | None = None, projection: str = "max", channel: int = 0,
                start: int = 0, stop: int | None = None) -> Iterator[np.ndarray]:
    """Yield the 2D (Y, X) frames of an OME-Zarr image one at a time.

    Parameters
    ----------
    path : str or Path
        The store (folder).
    axes, projection, channel
        As in :func:`segtopo.io.iter_frames`.
    start, stop : int
        Only frames ``start`` .. ``stop - 1`` (read from their chunks alone): a worker
        reads its own window of a movie.

    Yields
    ------
    frame : (Y, X) ndarray
        In the store's dtype (the mean projection gives float64). Never rescaled.
    """
    from segtopo.io import _PROJECTIONS, _reduce_plane

    check_choice(projection, _PROJECTIONS, name="projection")
    img = _Image(path, axes=axes)
    inner = img.axes[1:] if img.axes[0] == "T" else img.axes
    for block in img.blocks(start, stop):
        for plane in block:
            yield _reduce_plane(plane, inner, projection=projection, channel=channel,
                                path=img.path)


def iter_label_frames(path, *, axes: str | None = None) -> Iterator[np.ndarray]:
    """Yield the 2D label images of an OME-Zarr label image (or integer image), in order.

    Raises
    ------
    InputError
        The store has channels or Z, or its values are not labels.
    """
    img = _Image(path, axes=axes)
    if set(img.axes) - set("TYX"):
        raise InputError(f"{img.path}: has axes {img.axes}; a label image has t, y, x only")
    for block in img.blocks():
        for lab in block:
            yield check_labels(lab, source=img.path)


def _create(group, name, *, shape, chunks, dtype):
    if _zarr_major() >= 3:
        import numcodecs

        return group.create_array(name, shape=shape, chunks=chunks, dtype=dtype, fill_value=0,
                                  compressors=numcodecs.Zlib(level=1))
    import numcodecs

    return group.create_dataset(name, shape=shape, chunks=chunks, dtype=dtype, fill_value=0,
                                compressor=numcodecs.Zlib(level=1))


def _write(path, frames: Iterable[np.ndarray], *, n_frames: int, shape, dtype,
           pixel_size: float | None, frame_interval: float | None, label_of: str | None,
           is_label: bool) -> Path:
    from segtopo._atomic import atomic_dir

    zarr = _zarr()
    path = Path(path)
    shape = tuple(int(s) for s in shape)
    full = (int(n_frames), *shape)
    chunks = (1, min(shape[0], 1024), min(shape[1], 1024))
    with atomic_dir(path) as tmp:
        kw = {"zarr_format": 2} if _zarr_major() >= 3 else {}
        group = zarr.open_group(os.fspath(tmp), mode="w", **kw)
        arr = _create(group, "0", shape=full, chunks=chunks, dtype=np.dtype(dtype))
        count = 0
        for frame in frames:
            frame = np.asarray(frame)
            if count >= full[0] or frame.shape != shape:
                raise InputError(f"{path}: frame {count} has shape {frame.shape}; expected "
                                 f"{full[0]} frames of {shape}")
            arr[count] = frame.astype(dtype, copy=False)
            count += 1
        if count != full[0]:
            raise InputError(f"{path}: expected {full[0]} frames, got {count}")
        axes = [{"name": "t", "type": "time"}, {"name": "y", "type": "space"},
                {"name": "x", "type": "space"}]
        if frame_interval:
            axes[0]["unit"] = "second"
        if pixel_size:
            axes[1]["unit"] = axes[2]["unit"] = "micrometer"
        scale = [float(frame_interval or 1.0), float(pixel_size or 1.0),
                 float(pixel_size or 1.0)]
        attrs = {"multiscales": [{
            "version": _FORMAT, "name": path.name, "axes": axes,
            "datasets": [{"path": "0",
                          "coordinateTransformations": [{"type": "scale", "scale": scale}]}],
        }]}
        if is_label:
            attrs["image-label"] = {"version": _FORMAT}
            if label_of:
                rel = os.path.relpath(os.path.abspath(label_of), os.path.abspath(path))
                attrs["image-label"]["source"] = {"image": Path(rel).as_posix()}
        group.attrs.update(attrs)
    return path


def write_labels(path, frames: Iterable[np.ndarray], *, n_frames: int, shape,
                 dtype=np.uint16, pixel_size: float | None = None,
                 frame_interval: float | None = None, image: str | None = None) -> Path:
    """Write label frames, streamed, as an OME-Zarr label image (atomically).

    Parameters
    ----------
    path : str or Path
        The store to write (a folder, e.g. ``labels.ome.zarr``); an older one is replaced.
    frames : iterable of (Y, X) ndarray of int
        The label frames in time order (consumed one at a time).
    n_frames : int
    shape : (int, int)
    dtype : numpy dtype
        Stored integer type (labels must fit).
    pixel_size, frame_interval : float, optional
        Microns per pixel and seconds per frame, written as the axes' scales and units.
    image : str, optional
        The OME-Zarr image these labels belong to; written as their ``source.image``
        (a path relative to the labels), so a viewer opens the image beside them.

    Returns
    -------
    Path

    Examples
    --------
    >>> import tempfile, numpy as np
    >>> d = tempfile.mkdtemp()
    >>> lab = np.arange(12, dtype=np.int32).reshape(3, 4)
    >>> p = write_labels(f"{d}/labels.ome.zarr", [lab, lab], n_frames=2, shape=(3, 4),
    ...                  pixel_size=0.5)
    >>> [f.tolist() == lab.tolist() for f in iter_label_frames(p)]
    [True, True]
    >>> image_info(p).pixel_size
    0.5
    """
    return _write(path, frames, n_frames=n_frames, shape=shape, dtype=dtype,
                  pixel_size=pixel_size, frame_interval=frame_interval, label_of=image,
                  is_label=True)


def write_image(path, frames: Iterable[np.ndarray], *, n_frames: int, shape, dtype,
                pixel_size: float | None = None, frame_interval: float | None = None) -> Path:
    """Write 2D frames, streamed, as an OME-Zarr (NGFF 0.4) ``t, y, x`` image (atomically).

    For converting a TIFF movie to OME-Zarr (``frames = segtopo.io.iter_frames(tif)``) and
    for tests; parameters as in :func:`write_labels`.
    """
    return _write(path, frames, n_frames=n_frames, shape=shape, dtype=dtype,
                  pixel_size=pixel_size, frame_interval=frame_interval, label_of=None,
                  is_label=False)
