"""Reading and writing images, label images and the file layouts of the ecosystem.

Supported inputs
----------------
* 2D images and stacks in TIFF, OME-TIFF and ImageJ hyperstacks (via tifffile), and PNG
  (via OpenCV). Axes (T, Z, C, Y, X) come from the file's metadata; pass ``axes=`` to
  override. Z-stacks are reduced to a surface projection frame by frame (``"max"``, or
  ``"mean"``); pixel size and frame interval come from the metadata when present.
* Label images: integer images with one value per cell, 0 = membrane / background.
  Cellpose-style masks (``*_masks.tif`` / ``*_masks.png``) are label images, and so are the
  ``masks`` of Cellpose's ``*_seg.npy`` files and plain ``.npy`` arrays
  (:mod:`segtopo._npy`).
* Tissue Analyzer / Packing Analyzer folders: one sub-folder per image,
  ``<dir>/<name>/handCorrection.tif`` (or ``.png``), 8-bit, membrane = 255, cells are the
  4-connected regions of 0; RGB files are read from channel 0.

Frames are read one at a time (:func:`iter_frames`), so a long stack never sits whole in
memory.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from segtopo import _npy
from segtopo._atomic import write_tiff
from segtopo._tissue_analyzer import (  # noqa: F401 (_pair_set: the tests' oracle)
    _TA_NAMES,
    _pair_set,
    find_tissue_analyzer,
    labels_from_skeleton,
    skeleton_from_labels,
    write_tissue_analyzer,
)
from segtopo._validate import (
    InputError,
    check_choice,
    check_labels,
    check_positive,
    check_vertex_table,
)

__all__ = [
    "ImageInfo",
    "image_info",
    "iter_frames",
    "read_image",
    "read_labels",
    "iter_label_frames",
    "write_labels",
    "write_label_frames",
    "labels_from_skeleton",
    "ome_label_metadata",
    "skeleton_from_labels",
    "read_tissue_analyzer",
    "write_tissue_analyzer",
    "find_tissue_analyzer",
    "list_frame_files",
]

IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".npy")
_PROJECTIONS = ("max", "mean", "none")


@dataclasses.dataclass(frozen=True)
class ImageInfo:
    """What a file holds, read from its metadata without loading the pixels.

    Attributes
    ----------
    path : Path
    axes : str
        Axes of the stored series, e.g. ``"TYX"`` or ``"TZCYX"`` (``S`` = RGB samples).
    shape : tuple of int
    dtype : numpy.dtype
    n_frames : int
        Number of (T) frames; 1 for a single image.
    pixel_size : float or None
        Microns per pixel, when the metadata says.
    frame_interval : float or None
        Seconds between frames, when the metadata says.
    axes_guessed : bool
        True when the file does not say what its leading axis is (a plain multi-page TIFF)
        and it was read as time (``T``), as the README says; ``--axes`` overrides.
    """

    path: Path
    axes: str
    shape: tuple
    dtype: np.dtype
    n_frames: int
    pixel_size: float | None
    frame_interval: float | None
    axes_guessed: bool = False

    @property
    def n_channels(self) -> int:
        """Number of channels (C or RGB samples S); 1 when there are none."""
        return int(np.prod([s for a, s in zip(self.axes, self.shape, strict=True)
                            if a in "CS"], dtype=np.int64))


def _check_file(path) -> Path:
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder; check the path")
    if path.is_dir():
        raise InputError(f"{path}: is a folder; give an image file (or use the folder commands)")
    if path.suffix.lower() not in IMAGE_SUFFIXES:
        raise InputError(
            f"{path}: unsupported file type {path.suffix!r}; give a TIFF (.tif/.tiff), PNG "
            "or .npy (Cellpose _seg.npy)"
        )
    return path


def _tiff_pixel_size(tif) -> float | None:
    page = tif.pages[0]
    tags = page.tags
    if tif.is_ome and tif.ome_metadata:
        m = re.search(r'PhysicalSizeX="([0-9.eE+-]+)"', tif.ome_metadata)
        unit = re.search(r'PhysicalSizeXUnit="([^"]+)"', tif.ome_metadata)
        if m:
            size = float(m.group(1))
            scales = {"nm": 1e-3, "mm": 1e3, "cm": 1e4, "m": 1e6}
            scale = scales.get(unit.group(1) if unit else "", 1)
            return size * scale if size > 0 else None
    if "XResolution" not in tags:
        return None
    num, den = tags["XResolution"].value
    if num <= 0 or den <= 0 or (num == 1 and den == 1):
        return None
    px_per_unit = num / den
    unit = None
    if tif.is_imagej and tif.imagej_metadata:
        unit = str(tif.imagej_metadata.get("unit", "")).lower()
    res_unit = tags["ResolutionUnit"].value if "ResolutionUnit" in tags else 1
    if unit in ("micron", "um", "µm", "\\u00b5m", "microns"):
        return 1.0 / px_per_unit
    if unit == "nm":
        return 1e-3 / px_per_unit
    if unit == "mm":
        return 1e3 / px_per_unit
    if unit == "cm" or (unit is None and res_unit == 3):
        return 1e4 / px_per_unit
    if unit is None and res_unit == 2:  # inch
        return 25400.0 / px_per_unit
    return None


def _tiff_frame_interval(tif) -> float | None:
    if tif.is_imagej and tif.imagej_metadata and "finterval" in tif.imagej_metadata:
        value = float(tif.imagej_metadata["finterval"])
        return value if value > 0 else None
    if tif.is_ome and tif.ome_metadata:
        m = re.search(r'TimeIncrement="([0-9.eE+-]+)"', tif.ome_metadata)
        if m and float(m.group(1)) > 0:
            return float(m.group(1))
    return None


def _open_tiff(path: Path):
    import tifffile

    try:
        tif = tifffile.TiffFile(path)
        series = tif.series[0]
        _ = series.shape
    except Exception as exc:  # tifffile raises many types for broken files
        raise InputError(
            f"{path}: not a readable TIFF ({type(exc).__name__}: {exc}); "
            "check that the file is complete and re-export it"
        ) from None
    return tif, series


def _resolve_axes(stored: str, shape: tuple, axes: str | None, path: Path) -> str:
    """Map tifffile's axes letters onto T, Z, C, S, Y, X."""
    if axes is not None:
        axes = axes.upper()
        if len(axes) != len(shape) or not set(axes) <= set("TZCSYX") or len(set(axes)) != len(axes):
            raise InputError(
                f"{path}: axes {axes!r} do not fit the data of shape {shape}; give one letter "
                "per dimension from T, Z, C, Y, X (e.g. --axes TYX)"
            )
        return axes
    # tifffile uses I (generic sequence) and Q (unknown); treat a leading one as time
    mapped = stored.replace("I", "T").replace("Q", "T")
    if len(set(mapped)) != len(mapped):
        raise InputError(
            f"{path}: cannot tell the axes of shape {shape} (metadata says {stored!r}); "
            "give them with axes= / --axes, e.g. TZYX"
        )
    return mapped


def image_info(path, *, axes: str | None = None) -> ImageInfo:
    """Describe an image file (axes, shape, frames, pixel size, interval) without reading it.

    Parameters
    ----------
    path : str or Path
        TIFF, OME-TIFF, ImageJ hyperstack or PNG.
    axes : str, optional
        Override of the stored axes, one letter per dimension from ``TZCYX``.

    Returns
    -------
    ImageInfo
    """
    path = _check_file(path)
    if path.suffix.lower() == ".png":
        img = _read_png(path)
        ax = axes.upper() if axes else ("YXS" if img.ndim == 3 else "YX")
        return ImageInfo(path, ax, img.shape, img.dtype, 1, None, None)
    if path.suffix.lower() == ".npy":
        data = _npy.read_npy(path)
        ax, guessed = _npy.npy_axes(data, axes, path)
        n_frames = data.shape[ax.index("T")] if "T" in ax else 1
        return ImageInfo(path, ax, data.shape, data.dtype, int(n_frames), None, None, guessed)
    tif, series = _open_tiff(path)
    with tif:
        ax = _resolve_axes(series.axes, series.shape, axes, path)
        n_frames = series.shape[ax.index("T")] if "T" in ax else 1
        guessed = axes is None and any(c in series.axes for c in "IQ") and series.ndim >= 3
        return ImageInfo(
            path, ax, tuple(series.shape), np.dtype(series.dtype), int(n_frames),
            _tiff_pixel_size(tif), _tiff_frame_interval(tif), guessed,
        )


def _read_png(path: Path) -> np.ndarray:
    import cv2

    data = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise InputError(f"{path}: not a readable PNG; check that the file is complete")
    if img.ndim == 3:
        img = img[..., ::-1][..., :3] if img.shape[2] >= 3 else img  # BGR(A) -> RGB
        img = np.ascontiguousarray(img)
    return img


def _reduce_plane(plane: np.ndarray, axes: str, *, projection: str, channel: int, path):
    """Reduce one (Z, C, S, Y, X)-subset array to (Y, X)."""
    for letter in ("C", "S"):
        if letter in axes:
            i = axes.index(letter)
            if not 0 <= channel < plane.shape[i]:
                raise InputError(
                    f"{path}: channel {channel} does not exist (the file has "
                    f"{plane.shape[i]}); choose --channel between 0 and {plane.shape[i] - 1}"
                )
            plane = np.take(plane, channel, axis=i)
            axes = axes.replace(letter, "")
    if "Z" in axes:
        i = axes.index("Z")
        if projection == "none" and plane.shape[i] > 1:
            raise InputError(
                f"{path}: has {plane.shape[i]} z-slices; choose a projection "
                "(projection='max' or 'mean', --projection max)"
            )
        plane = plane.max(axis=i) if projection in ("max", "none") else plane.mean(axis=i)
        axes = axes.replace("Z", "")
    return plane


def iter_frames(
    path, *, axes: str | None = None, projection: str = "max", channel: int = 0
) -> Iterator[np.ndarray]:
    """Yield the 2D (Y, X) frames of an image file one at a time.

    Parameters
    ----------
    path : str or Path
        TIFF / OME-TIFF / ImageJ hyperstack / PNG.
    axes : str, optional
        Override of the stored axes (letters from ``TZCYX``).
    projection : {"max", "mean", "none"}
        How a Z-stack is reduced to a surface image: the maximum-intensity projection
        (default) or the mean; ``"none"`` makes a Z-stack an error.
    channel : int
        Which channel (C or RGB sample) to read.

    Yields
    ------
    frame : (Y, X) ndarray
        In the file's dtype (the mean projection gives float64). Never rescaled.
    """
    check_choice(projection, _PROJECTIONS, name="projection")
    path = _check_file(path)
    if path.suffix.lower() == ".png":
        img = _read_png(path)
        ax = axes.upper() if axes else ("YXS" if img.ndim == 3 else "YX")
        yield _reduce_plane(img, ax, projection=projection, channel=channel, path=path)
        return
    if path.suffix.lower() == ".npy":
        yield from _iter_npy(path, axes, projection=projection, channel=channel)
        return
    tif, series = _open_tiff(path)
    with tif:
        ax = _resolve_axes(series.axes, series.shape, axes, path)
        if "Y" not in ax or "X" not in ax:
            raise InputError(f"{path}: axes {ax!r} have no Y and X; give --axes")
        shape = series.shape
        yx = [i for i, a in enumerate(ax) if a in "YXS"]
        if yx != list(range(len(ax) - len(yx), len(ax))):
            raise InputError(
                f"{path}: axes {ax!r} do not end with the image plane (Y, X); re-save the "
                "stack in T, Z, C, Y, X order"
            )
        outer_axes = ax[: len(ax) - len(yx)]
        outer_shape = shape[: len(outer_axes)]
        n_pages = int(np.prod(outer_shape, dtype=np.int64)) if outer_shape else 1
        pages = series.pages
        if len(pages) != n_pages:
            # a series whose pages do not map one-to-one onto planes: read it whole
            try:
                data = series.asarray()
            except Exception as exc:
                raise InputError(
                    f"{path}: the pixel data cannot be read ({type(exc).__name__}: {exc}); "
                    "the file may be truncated: re-export it"
                ) from None
            planes = data.reshape((n_pages, *shape[len(outer_axes):]))
            get_plane = planes.__getitem__
        else:
            def get_plane(k):
                try:
                    return pages[k].asarray()
                except Exception as exc:
                    raise InputError(
                        f"{path}: plane {k} cannot be read ({type(exc).__name__}: {exc}); "
                        "the file may be truncated: re-export it"
                    ) from None
        n_t = outer_shape[outer_axes.index("T")] if "T" in outer_axes else 1
        per_t = n_pages // n_t
        inner_axes = outer_axes.replace("T", "")
        inner_shape = tuple(s for a, s in zip(outer_axes, outer_shape, strict=True) if a != "T")
        if "T" in outer_axes and outer_axes.index("T") != 0:
            raise InputError(
                f"{path}: time is not the outermost axis ({ax!r}); re-save as T, Z, C, Y, X"
            )
        for t in range(n_t):
            stack = np.stack([get_plane(t * per_t + k) for k in range(per_t)])
            stack = stack.reshape(inner_shape + stack.shape[1:])
            yield _reduce_plane(
                stack, inner_axes + ax[len(outer_axes):], projection=projection,
                channel=channel, path=path,
            )


def _iter_npy(path: Path, axes, *, projection: str, channel: int):
    """Frames of a ``.npy`` array (memory-mapped) or of a Cellpose file's masks."""
    data = _npy.read_npy(path)
    ax, _ = _npy.npy_axes(data, axes, path)
    if "Y" not in ax or "X" not in ax:
        raise InputError(f"{path}: axes {ax!r} have no Y and X; give --axes")
    if "T" not in ax:
        yield np.asarray(_reduce_plane(data, ax, projection=projection, channel=channel,
                                       path=path))
        return
    data = np.moveaxis(data, ax.index("T"), 0)
    inner = ax.replace("T", "")
    for frame in data:
        yield np.asarray(_reduce_plane(frame, inner, projection=projection, channel=channel,
                                       path=path))


def read_image(path, *, axes: str | None = None, projection: str = "max", channel: int = 0):
    """Read an image file whole: (Y, X) for one frame, (T, Y, X) for a time-lapse.

    See :func:`iter_frames` for the parameters. Prefer :func:`iter_frames` for long stacks.

    Returns
    -------
    image : (Y, X) or (T, Y, X) ndarray
    """
    frames = list(iter_frames(path, axes=axes, projection=projection, channel=channel))
    return frames[0] if len(frames) == 1 else np.stack(frames)


def read_labels(path, *, axes: str | None = None, background: int = 0) -> np.ndarray:
    """Read a label image or label stack (integer; 0 = membrane / background).

    Tissue Analyzer folders are accepted too (see :func:`read_tissue_analyzer`).

    Returns
    -------
    labels : (Y, X) or (T, Y, X) ndarray of int
    """
    frames = list(iter_label_frames(path, axes=axes, background=background))
    return frames[0] if len(frames) == 1 else np.stack(frames)


def iter_label_frames(path, *, axes: str | None = None, background: int = 0):
    """Yield the 2D label images of a label file, label stack, folder of frames or TA folder.

    Parameters
    ----------
    path : str or Path
        A label image (TIFF/PNG, e.g. Cellpose ``*_masks.tif``), a (T, Y, X) label stack,
        a folder of per-frame label images (sorted by name), or a Tissue Analyzer folder.
    axes : str, optional
        Axes override for stacks.
    background : int
        Only checked here to be a non-negative integer; it is used by the topology stage.

    Yields
    ------
    labels : (Y, X) ndarray of int
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder; check the path")
    if int(background) < 0:
        raise InputError(f"background label must be >= 0, got {background}")
    if path.is_dir():
        ta = find_tissue_analyzer(path)
        if ta:
            for name in ta:
                yield read_tissue_analyzer(path / name)
            return
        files = list_frame_files(path)
        shape = None
        for f in files:
            for lab in iter_label_frames(f, axes=axes, background=background):
                if shape is not None and lab.shape != shape:
                    raise InputError(
                        f"{f}: frame of shape {lab.shape} differs from the earlier frames "
                        f"{shape}; all frames of a time-lapse must have one shape"
                    )
                shape = lab.shape
                yield lab
        return
    info = image_info(path, axes=axes)
    if "C" in info.axes or "S" in info.axes:
        raise InputError(
            f"{path}: has colour channels (axes {info.axes}); a label image has one integer "
            "per pixel: export the labels as a single-channel integer image"
        )
    if "Z" in info.axes:
        raise InputError(f"{path}: label stacks with Z are not supported; give 2D labels per frame")
    for lab in iter_frames(path, axes=axes):
        yield check_labels(lab, source=path)


def list_frame_files(folder) -> list[Path]:
    """Return the image files of a folder sorted by name (natural order of numbers).

    Raises InputError when the folder has none, or when the numbered frames skip a number.
    """
    folder = Path(folder)
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    files = [p for p in files if not p.name.startswith(".")]
    if not files:
        raise InputError(
            f"{folder}: no .tif/.tiff/.png/.npy images in this folder; point to a folder of "
            "frames"
        )

    def key(p: Path):
        return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]

    files.sort(key=key)
    numbers = []
    for p in files:
        m = re.findall(r"(\d+)", p.stem)
        numbers.append(int(m[-1]) if m else None)
    if len(files) > 1 and None not in numbers:
        steps = np.diff(numbers)
        if np.any(steps != 1):
            gap = int(np.argmax(steps != 1))
            raise InputError(
                f"{folder}: frame files are not consecutive ({files[gap].name} is followed by "
                f"{files[gap + 1].name}); add the missing frames or renumber them"
            )
    return files


def _label_tiff_options(ndim: int, dtype, pixel_size, frame_interval) -> dict:
    """Options of tifffile writing a label image with its pixel size and frame interval.

    uint16 labels go in an ImageJ hyperstack (``unit``, ``finterval``, resolution tags),
    larger ones in an OME-TIFF (``PhysicalSizeX/Y``, ``TimeIncrement``); both are read
    back by :func:`image_info`.
    """
    axes = "TYX" if ndim == 3 else "YX"
    if pixel_size is not None:
        check_positive(pixel_size, name="pixel_size")
    if frame_interval is not None:
        check_positive(frame_interval, name="frame_interval")
    if np.dtype(dtype) == np.uint16:
        meta = {"axes": axes}
        kw = {"imagej": True, "compression": None, "metadata": meta}
        if pixel_size:
            meta["unit"] = "um"
            kw["resolution"] = (1.0 / pixel_size, 1.0 / pixel_size)
        if frame_interval and ndim == 3:
            meta["finterval"] = float(frame_interval)
        return kw
    key = f"segtopo labels {ndim} {np.dtype(dtype)} {pixel_size} {frame_interval}"
    return {"ome": True, "metadata": ome_label_metadata(axes, pixel_size, frame_interval, key)}


def ome_label_metadata(axes: str, pixel_size, frame_interval, key: str) -> dict:
    """The tifffile ``metadata`` of an OME-TIFF label image: axes, pixel size, frame interval.

    Its UUID is derived from ``key`` (what the file holds): tifffile draws a random one
    otherwise, and the same labels would not give the same bytes.
    """
    import uuid

    meta = {"axes": axes, "UUID": f"urn:uuid:{uuid.uuid5(uuid.NAMESPACE_URL, key)}"}
    if pixel_size:
        meta.update(PhysicalSizeX=float(pixel_size), PhysicalSizeXUnit="µm",
                    PhysicalSizeY=float(pixel_size), PhysicalSizeYUnit="µm")
    if frame_interval and "T" in axes:
        meta.update(TimeIncrement=float(frame_interval), TimeIncrementUnit="s")
    return meta


VERTEX_TAG = 65110
"""Private TIFF tag (ASCII, JSON) holding the vertex decisions of a 2-D label image."""

_VERTEX_FORMAT = "segtopo.vertex_decisions"


def _vertex_tags(vertices) -> list:
    """Tifffile ``extratags`` carrying a vertex-decision table as JSON (none for None)."""
    if vertices is None:
        return []
    return [(VERTEX_TAG, "s", 0, vertex_decisions_json(vertices), True)]


def _vertex_ints() -> list[str]:
    """The integer columns of a vertex-decision table: the four labels and the contact."""
    from segtopo import _columns as C

    return [C.LABEL_A, C.LABEL_B, C.LABEL_C, C.LABEL_D, C.CONTACT]


def vertex_decisions_json(vertices) -> str:
    """A vertex-decision table as the JSON text :func:`write_labels` stores.

    The same text goes into a label TIFF's tag :data:`VERTEX_TAG` and into the sidecar
    ``segtopo run`` writes beside an OME-Zarr label image; read back by
    :func:`vertex_decisions_from_json`.
    """
    import json

    from segtopo import _columns as C

    check_vertex_table(vertices)
    ints = _vertex_ints()
    rows = [
        [*map(int, r[:5]), *(None if not np.isfinite(x) else round(float(x), 4)
                             for x in r[5:7]), bool(r[7])]
        for r in vertices[[*ints, C.SHORT_EDGE, C.SHORT_EDGE_SE, C.AMBIGUOUS]].itertuples(
            index=False, name=None)
    ]
    return json.dumps({"format": _VERTEX_FORMAT, "version": 1,
                       "columns": list(C.VERTEX_COLUMNS), "rows": rows},
                      separators=(",", ":"))


def vertex_decisions_from_json(text):
    """The table of :func:`vertex_decisions_json` text, or None when it is not one.

    Examples
    --------
    >>> import pandas as pd
    >>> from segtopo import _columns as C
    >>> v = pd.DataFrame([[1, 2, 3, 4, 1, 1.5, 0.25, False]], columns=list(C.VERTEX_COLUMNS))
    >>> back = vertex_decisions_from_json(vertex_decisions_json(v))
    >>> back.equals(v.astype(back.dtypes))
    True
    >>> vertex_decisions_from_json("not json") is None
    True
    """
    import json

    import pandas as pd

    from segtopo import _columns as C

    try:
        data = json.loads(text)
    except (TypeError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != _VERTEX_FORMAT:
        return None
    if data.get("columns") != list(C.VERTEX_COLUMNS):
        return None
    table = pd.DataFrame(data["rows"], columns=list(C.VERTEX_COLUMNS))
    ints = _vertex_ints()
    return table.astype({**dict.fromkeys(ints, np.int64), C.SHORT_EDGE: float,
                         C.SHORT_EDGE_SE: float, C.AMBIGUOUS: bool})


def read_vertex_decisions(path):
    """The vertex decisions ``segtopo segment`` stored in a 2-D label TIFF, or None.

    ``segment(image, return_vertices=True)`` decides from the raw image which candidate
    four-cell vertices are resolved; :func:`write_labels` (``vertices=``) stores that
    table in the file (private tag :data:`VERTEX_TAG`, JSON), so that
    ``topology.cell_table(labels, vertices=read_vertex_decisions(path))`` flags as the
    raw image decided without it. ``segtopo run`` stores them the same way in the
    ``labels.tif`` of a single raw image. None for a file without them (any other TIFF,
    a stack, a PNG, a folder), or whose entry cannot be read.

    Returns
    -------
    vertices : DataFrame or None
        Columns :data:`segtopo._columns.VERTEX_COLUMNS`.
    """
    import tifffile

    path = Path(path)
    if not path.is_file() or path.suffix.lower() not in (".tif", ".tiff"):
        return None
    try:
        with tifffile.TiffFile(path) as tif:
            tag = tif.pages.first.tags.get(VERTEX_TAG)  # most files: no tag, done
            if tag is None or len(tif.pages) != 1:
                return None
            text = tag.value
    except (OSError, ValueError, tifffile.TiffFileError):
        return None
    return vertex_decisions_from_json(text)


def write_labels(path, labels, *, imagej: bool = True, pixel_size: float | None = None,
                 frame_interval: float | None = None, vertices=None) -> Path:
    """Write a label image or (T, Y, X) label stack as an integer TIFF, atomically.

    The dtype is the smallest of uint16 / uint32 that holds the labels. The pixel size
    (microns) and frame interval (seconds), when given, are written into the file
    (ImageJ tags for uint16, OME for uint32) and read back by :func:`image_info`.
    ``vertices`` (2-D labels only): the vertex decisions of
    ``segment(image, return_vertices=True)``, stored for :func:`read_vertex_decisions`.

    Examples
    --------
    >>> import numpy as np, tempfile, pathlib
    >>> f = pathlib.Path(tempfile.mkdtemp()) / "labels.tif"
    >>> _ = write_labels(f, np.ones((2, 8, 9), int), pixel_size=0.25, frame_interval=180)
    >>> info = image_info(f)
    >>> info.axes, info.pixel_size, info.frame_interval
    ('TYX', 0.25, 180.0)
    """
    labels = check_labels(labels, ndim=(2, 3))
    if vertices is not None and labels.ndim != 2:
        raise InputError("vertex decisions are stored with a 2-D label image only")
    extra = {"extratags": _vertex_tags(vertices)} if vertices is not None else {}
    dtype = np.uint16 if labels.max(initial=0) < 2**16 else np.uint32
    if not imagej and dtype == np.uint16 and pixel_size is None and frame_interval is None:
        return write_tiff(path, labels.astype(dtype, copy=False), **extra)
    kwargs = _label_tiff_options(labels.ndim, dtype, pixel_size, frame_interval)
    return write_tiff(path, labels.astype(dtype, copy=False), **kwargs, **extra)


def write_label_frames(path, frames, *, n_frames: int, shape, pixel_size: float | None = None,
                       frame_interval: float | None = None, vertices=None) -> Path:
    """Stream 2-D uint16 label frames into one label TIFF, atomically.

    A (T, Y, X) stack when ``n_frames`` > 1, with pixel size and frame interval as in
    :func:`write_labels`. ``frames`` is consumed lazily: one frame is held at a time.
    ``vertices``: the vertex decisions of a single frame (as :func:`write_labels`).
    """
    import tifffile

    from segtopo._atomic import atomic_path

    ndim = 3 if n_frames > 1 else 2
    full = (n_frames, *shape) if ndim == 3 else tuple(shape)
    kwargs = _label_tiff_options(ndim, np.uint16, pixel_size, frame_interval)
    if vertices is not None:
        if n_frames != 1:
            raise InputError("vertex decisions are stored with a 2-D label image only")
        kwargs["extratags"] = _vertex_tags(vertices)

    def pages():
        for lab in frames:
            yield np.asarray(lab, dtype=np.uint16)

    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, pages(), shape=full, dtype=np.uint16, **kwargs)
    return Path(path)


def read_tissue_analyzer(folder) -> np.ndarray:
    """Read the hand-corrected skeleton of one Tissue Analyzer image folder as labels.

    Parameters
    ----------
    folder : str or Path
        ``<dir>/<name>/`` holding ``handCorrection.tif`` (or ``.png``).

    Returns
    -------
    labels : (Y, X) ndarray of int32
        See :func:`labels_from_skeleton`.
    """
    folder = Path(folder)
    for n in _TA_NAMES:
        f = folder / n
        if f.is_file():
            frame = next(iter_frames(f))
            return labels_from_skeleton(frame, source=f)
    raise InputError(
        f"{folder}: no handCorrection.tif or handCorrection.png; a Tissue Analyzer folder has "
        "one sub-folder per image holding its hand-corrected skeleton"
    )
