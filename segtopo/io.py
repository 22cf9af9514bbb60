"""Reading and writing images, label images and the file layouts of the ecosystem.

Supported inputs
----------------
* 2D images and stacks in TIFF, OME-TIFF and ImageJ hyperstacks (via tifffile), and PNG
  (via OpenCV). Axes (T, Z, C, Y, X) come from the file's metadata; pass ``axes=`` to
  override. Z-stacks are reduced to a surface projection frame by frame (``"max"``, or
  ``"mean"``); pixel size and frame interval come from the metadata when present.
* Label images: integer images with one value per cell, 0 = membrane / background.
  Cellpose-style masks (``*_masks.tif`` / ``*_masks.png``) are label images.
* Tissue Analyzer / Packing Analyzer folders: one sub-folder per image,
  ``<dir>/<name>/handCorrection.tif`` (or ``.png``), 8-bit, membrane = 255, cells are the
  4-connected regions of 0; RGB files are read from channel 0.

Frames are read one at a time (:func:`iter_frames`), so a long stack never sits whole in
memory.
"""

from __future__ import annotations

import dataclasses
import itertools
import re
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from scipy import ndimage as ndi

from segtopo._atomic import write_tiff
from segtopo._validate import InputError, check_choice, check_labels, check_positive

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
    "skeleton_from_labels",
    "read_tissue_analyzer",
    "write_tissue_analyzer",
    "find_tissue_analyzer",
    "list_frame_files",
]

IMAGE_SUFFIXES = (".tif", ".tiff", ".png")
_PROJECTIONS = ("max", "mean", "none")
_TA_NAMES = ("handCorrection.tif", "handCorrection.png")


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
            f"{path}: unsupported file type {path.suffix!r}; give a TIFF (.tif/.tiff) or PNG"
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
            f"{folder}: no .tif/.tiff/.png images in this folder; point to a folder of frames"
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
    import uuid  # tifffile draws a random UUID otherwise: same labels, same bytes

    key = f"segtopo labels {ndim} {np.dtype(dtype)} {pixel_size} {frame_interval}"
    meta = {"axes": axes, "UUID": f"urn:uuid:{uuid.uuid5(uuid.NAMESPACE_URL, key)}"}
    if pixel_size:
        meta.update(PhysicalSizeX=float(pixel_size), PhysicalSizeXUnit="µm",
                    PhysicalSizeY=float(pixel_size), PhysicalSizeYUnit="µm")
    if frame_interval and ndim == 3:
        meta.update(TimeIncrement=float(frame_interval), TimeIncrementUnit="s")
    return {"ome": True, "metadata": meta}


def write_labels(path, labels, *, imagej: bool = True, pixel_size: float | None = None,
                 frame_interval: float | None = None) -> Path:
    """Write a label image or (T, Y, X) label stack as an integer TIFF, atomically.

    The dtype is the smallest of uint16 / uint32 that holds the labels. The pixel size
    (microns) and frame interval (seconds), when given, are written into the file
    (ImageJ tags for uint16, OME for uint32) and read back by :func:`image_info`.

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
    dtype = np.uint16 if labels.max(initial=0) < 2**16 else np.uint32
    if not imagej and dtype == np.uint16 and pixel_size is None and frame_interval is None:
        return write_tiff(path, labels.astype(dtype, copy=False))
    kwargs = _label_tiff_options(labels.ndim, dtype, pixel_size, frame_interval)
    return write_tiff(path, labels.astype(dtype, copy=False), **kwargs)


def write_label_frames(path, frames, *, n_frames: int, shape, pixel_size: float | None = None,
                       frame_interval: float | None = None) -> Path:
    """Stream 2-D uint16 label frames into one label TIFF, atomically.

    A (T, Y, X) stack when ``n_frames`` > 1, with pixel size and frame interval as in
    :func:`write_labels`. ``frames`` is consumed lazily: one frame is held at a time.
    """
    import tifffile

    from segtopo._atomic import atomic_path

    ndim = 3 if n_frames > 1 else 2
    full = (n_frames, *shape) if ndim == 3 else tuple(shape)
    kwargs = _label_tiff_options(ndim, np.uint16, pixel_size, frame_interval)

    def pages():
        for lab in frames:
            yield np.asarray(lab, dtype=np.uint16)

    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, pages(), shape=full, dtype=np.uint16, **kwargs)
    return Path(path)


def labels_from_skeleton(skeleton, *, source=None) -> np.ndarray:
    """Label the cells of a membrane skeleton (Tissue Analyzer convention).

    Parameters
    ----------
    skeleton : (Y, X) or (Y, X, 3|4) ndarray
        Membrane = non-zero (255 in Tissue Analyzer), cells = the 4-connected regions of 0.
        RGB(A) input is read from channel 0.

    Returns
    -------
    labels : (Y, X) ndarray of int32
        0 on the membrane, 1..N for the cells in raster order.
    """
    sk = np.asarray(skeleton)
    if sk.ndim == 3 and sk.shape[2] in (3, 4):
        sk = sk[..., 0]
    if sk.ndim != 2:
        raise InputError(
            f"{source or 'skeleton'}: expected a 2D membrane skeleton, got shape {sk.shape}"
        )
    cells = sk == 0
    labels, n = ndi.label(cells, structure=ndi.generate_binary_structure(2, 1))
    if n == 0:
        raise InputError(
            f"{source or 'skeleton'}: has no cells (no pixel is 0); Tissue Analyzer skeletons "
            "have membrane = 255 and cells = 0"
        )
    return labels.astype(np.int32, copy=False)


_N4 = ((-1, 0), (1, 0), (0, -1), (0, 1))


def _shifted(a: np.ndarray, dy: int, dx: int, fill) -> np.ndarray:
    """``out[y, x] = a[y + dy, x + dx]``, ``fill`` outside the image."""
    k = max(abs(dy), abs(dx), 1)
    p = np.pad(a, k, constant_values=fill)
    return p[k + dy:k + dy + a.shape[0], k + dx:k + dx + a.shape[1]]


def _pair_set(lab: np.ndarray, background: int = 0) -> set:
    """Cell pairs in contact, by the rule of :func:`segtopo.topology.neighbor_pairs`.

    Direct 4-adjacency, or facing each other across one 0 pixel along a row or a column;
    pairs with ``background`` are left out. (Kept here so that io does not import the
    topology stage; the tests check both give the same pairs.)
    """
    mem_h = lab[:, 1:-1] == 0
    mem_v = lab[1:-1, :] == 0
    a = np.concatenate([lab[:, :-1].ravel(), lab[:-1, :].ravel(),
                        lab[:, :-2][mem_h], lab[:-2, :][mem_v]])
    b = np.concatenate([lab[:, 1:].ravel(), lab[1:, :].ravel(),
                        lab[:, 2:][mem_h], lab[2:, :][mem_v]])
    keep = (a != b) & (a > 0) & (b > 0)
    if background > 0:
        keep &= (a != background) & (b != background)
    lo, hi = np.minimum(a[keep], b[keep]), np.maximum(a[keep], b[keep])
    return set(zip(lo.tolist(), hi.tolist(), strict=True))


def _release(m: np.ndarray, lab: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    """Give membrane pixels back to their cell wherever the cells stay 4-separated.

    A membrane pixel is released when each 4-neighbour is membrane or of its own label,
    and at least one is a (non-membrane) pixel of its label. Done on the two colours of a
    checkerboard in turn, so that no two 4-adjacent pixels are released at once.
    """
    parity = np.add.outer(np.arange(lab.shape[0]), np.arange(lab.shape[1])) % 2
    while True:
        changed = False
        for colour in (0, 1):
            ok = m & ~fixed & (parity == colour)
            joins = np.zeros(lab.shape, bool)
            for dy, dx in _N4:
                nm = _shifted(m, dy, dx, True)
                same = _shifted(lab, dy, dx, -1) == lab
                ok &= nm | same
                joins |= ~nm & same
            ok &= joins
            if ok.any():
                m[ok] = False
                changed = True
        if not changed:
            return m


def _unmark(m, lab, fixed, y, x) -> bool:
    """Give pixel (y, x) back to its cell; 4-neighbours of other cells become membrane."""
    if fixed[y, x]:
        return False
    h, w = lab.shape
    m[y, x] = False
    own = False
    for dy, dx in _N4:
        q = (y + dy, x + dx)
        if 0 <= q[0] < h and 0 <= q[1] < w and not m[q]:
            if lab[q] != lab[y, x]:
                m[q] = True
            else:
                own = True
    if not own:  # an island: join it to its cell through its own membrane neighbours
        for dy, dx in _N4:
            q = (y + dy, x + dx)
            if 0 <= q[0] < h and 0 <= q[1] < w and m[q] and lab[q] == lab[y, x] \
                    and not fixed[q]:
                m[q] = False
                for ey, ex in _N4:
                    r = (q[0] + ey, q[1] + ex)
                    if 0 <= r[0] < h and 0 <= r[1] < w and not m[r] and lab[r] != lab[q]:
                        m[r] = True
    return True


def _blocks(m: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    """Upper-left corners of 2 x 2 blocks of membrane between cells.

    Blocks with a pixel that is 0 / outside in the labels do not count: there a thick
    membrane region is what the labels say.
    """
    free = ~(fixed[:-1, :-1] | fixed[1:, :-1] | fixed[:-1, 1:] | fixed[1:, 1:])
    return m[:-1, :-1] & m[1:, :-1] & m[:-1, 1:] & m[1:, 1:] & free


def _window_score(m, lab, fixed, target) -> int:
    """Score of a window: the higher, the closer its skeleton is to the labels.

    True pairs minus twice the false ones, minus three per extra piece of a cell and one
    per 2 x 2 block of membrane (not counting the outside / 0 regions).
    """
    rw = np.where(m | fixed, 0, lab)
    pairs = _pair_set(rw)
    n_pieces = ndi.label(rw > 0)[1]  # cells never 4-touch, so this counts pieces
    n_cells = np.unique(rw[rw > 0]).size
    blocks = int(_blocks(m, fixed).sum())
    return len(pairs & target) - 2 * len(pairs - target) - 3 * (n_pieces - n_cells) - blocks


def _improve(m, lab, fixed, target, y, x, *, thorough: bool = False, reach: int = 2,
             margin: int = 5) -> bool:
    """Try flipping one or two membrane pixels near (y, x); keep the best that helps.

    Pairs of flips are tried only when no single flip helps; ``thorough`` tries them
    all, and then three or four membrane pixels given back at once.

    Works on a window around (y, x): a flip and the pixels it forces change at most
    ``reach + 2`` pixels away, well inside the ``margin`` the score looks at.
    """
    y0, x0 = max(0, y - reach - margin), max(0, x - reach - margin)
    sl = (slice(y0, y + reach + margin + 1), slice(x0, x + reach + margin + 1))
    ms, ls, fs = m[sl], lab[sl], fixed[sl]
    cy, cx = y - y0, x - x0
    labs_before = np.unique(np.where(ms | fs, 0, ls))
    base = _window_score(ms, ls, fs, target)
    moves = [(py, px)
             for py in range(max(0, cy - reach), min(ms.shape[0], cy + reach + 1))
             for px in range(max(0, cx - reach), min(ms.shape[1], cx + reach + 1))
             if not fs[py, px]]

    def apply(trial, p):
        if trial[p]:
            return _unmark(trial, ls, fs, *p)
        trial[p] = True
        return True

    best, best_m = base, None
    singles = [(p,) for p in moves]
    doubles = list(itertools.combinations(moves, 2))
    groups = [singles, doubles]
    if thorough:  # up to four cell pixels given back at once (a vertex redrawn)
        marked = [p for p in moves if ms[p]]
        groups += [list(itertools.combinations(marked, 3)),
                   list(itertools.combinations(marked, 4))]
    for group in groups:  # more flips only when fewer do not help
        for flips in group:
            trial = ms.copy()
            if not all(apply(trial, p) for p in flips):
                continue
            sc = _window_score(trial, ls, fs, target)
            if sc > best and np.isin(labs_before, np.where(trial | fs, 0, ls)).all():
                best, best_m = sc, trial
        if best_m is not None and not thorough:
            break
    if best_m is None:
        return False
    m[sl] = best_m
    return True


def _trouble_spots(m, lab, fixed, target):
    """Pixels where the skeleton goes wrong.

    Where a pair is lost or invented, a cell is cut in pieces, or a 2 x 2 block of
    membrane sits.
    """
    rw = np.where(m | fixed, 0, lab)
    have = _pair_set(rw)
    spots = []
    for a, b in sorted((target - have) | (have - target)):
        near = ndi.binary_dilation(lab == b, iterations=2)
        ys, xs = np.nonzero((lab == a) & near)
        if ys.size:
            spots.append((int(ys[ys.size // 2]), int(xs[ys.size // 2])))
    ys, xs = np.nonzero(_blocks(m, fixed))
    spots += list(zip(ys.tolist(), xs.tolist(), strict=True))
    pieces, n = ndi.label(rw > 0)
    if n > np.unique(rw[rw > 0]).size:
        counts = np.bincount(pieces.ravel())
        first = {}
        for piece in np.argsort(-counts[1:], kind="stable") + 1:  # largest piece first
            ys, xs = np.nonzero(pieces == piece)
            v = int(rw[ys[0], xs[0]])
            if v in first:
                spots.append((int(ys[0]), int(xs[0])))
            first.setdefault(v, piece)
    return spots


def _repair(m, lab, fixed, target, *, rounds: int = 6):
    """Local search around every lost or invented pair, cut cell and 2 x 2 block.

    First the quick search, then the thorough one where trouble remains.
    """
    for thorough in (False, True):
        for _ in range(rounds):
            spots = _trouble_spots(m, lab, fixed, target)
            if not spots:
                return m
            changed = False
            for y, x in spots:
                changed |= _improve(m, lab, fixed, target, y, x, thorough=thorough)
            if not changed:
                break
    return m


def skeleton_from_labels(labels, *, background: int = 0) -> np.ndarray:
    """Return an 8-bit Tissue Analyzer skeleton (membrane 255) separating every cell.

    Written as Tissue Analyzer writes: the cells are the 4-connected regions of 0, the
    membranes 1-pixel, 8-connected lines between them, with no 2 x 2 block of membrane
    between cells. Read back (:func:`labels_from_skeleton`), every cell keeps its
    neighbours by the rule of :func:`segtopo.topology.neighbor_pairs` (cells touching
    directly or across one membrane pixel): the membrane goes on one side of each
    boundary, pixels that are not needed to separate two cells are given back to their
    cell, and where a contact of one or two pixels is lost at a vertex (or two cells
    would face each other across one pixel without touching), the membrane of a few
    pixels around it is chosen by trying every pattern.

    Parameters
    ----------
    labels : (Y, X) ndarray of int
        0 = membrane / background (kept as membrane).
    background : int
        Label of an outside region besides 0 (written as membrane, not as a cell).

    Returns
    -------
    skeleton : (Y, X) ndarray of uint8
        255 on the membrane, 0 in the cells.

    Examples
    --------
    >>> import numpy as np
    >>> lab = np.repeat(np.repeat(np.array([[1, 2], [3, 4]]), 3, 0), 3, 1)
    >>> (skeleton_from_labels(lab) // 255)
    array([[0, 0, 1, 0, 0, 0],
           [0, 0, 1, 0, 0, 0],
           [1, 1, 1, 1, 1, 1],
           [0, 0, 1, 0, 0, 0],
           [0, 0, 1, 0, 0, 0],
           [0, 0, 1, 0, 0, 0]], dtype=uint8)
    """
    lab = check_labels(labels).astype(np.int64)
    fixed = lab == 0
    if background:
        fixed |= lab == int(background)
    cells = np.where(fixed, 0, lab)
    # the membrane on the upper / left side of every boundary between two cells
    m = fixed.copy()
    m[:, :-1] |= (cells[:, :-1] != cells[:, 1:]) & (cells[:, :-1] > 0) & (cells[:, 1:] > 0)
    m[:-1, :] |= (cells[:-1, :] != cells[1:, :]) & (cells[:-1, :] > 0) & (cells[1:, :] > 0)
    m = _release(m, lab, fixed)
    target = _pair_set(lab, int(background))
    m = _repair(m, lab, fixed, target)
    have = _pair_set(np.where(m | fixed, 0, lab))
    if have != target:
        bad = sorted((target - have) | (have - target))
        warnings.warn(
            f"{len(bad)} cell pair(s) could not keep their contact in a 1-pixel skeleton "
            f"(cells only a few pixels wide there): {bad[:5]}; their neighbour counts will "
            "differ when the skeleton is read back", UserWarning, stacklevel=2)
    return np.where(m, 255, 0).astype(np.uint8)


def find_tissue_analyzer(folder) -> list[str]:
    """Return the names of the Tissue Analyzer image folders inside ``folder`` (sorted).

    A folder counts when it holds ``handCorrection.tif`` or ``handCorrection.png``. When
    ``folder`` itself is such an image folder, ``["."]`` is returned.
    """
    folder = Path(folder)
    if any((folder / n).is_file() for n in _TA_NAMES):
        return ["."]
    names = [
        d.name for d in folder.iterdir()
        if d.is_dir() and any((d / n).is_file() for n in _TA_NAMES)
    ]
    return sorted(names, key=lambda s: [int(t) if t.isdigit() else t
                                        for t in re.split(r"(\d+)", s)])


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


def write_tissue_analyzer(folder, name: str, labels_or_skeleton, *, background: int = 0) -> Path:
    """Write ``<folder>/<name>/handCorrection.tif`` (8-bit, membrane 255) for Tissue Analyzer.

    Parameters
    ----------
    folder : str or Path
    name : str
        The image name (the sub-folder).
    labels_or_skeleton : (Y, X) ndarray
        A label image (converted with :func:`skeleton_from_labels`, which keeps every
        cell's neighbours) or an 8-bit skeleton with values 0 and 255.
    background : int
        Label of an outside region besides 0 (e.g. 1), written as membrane.

    Returns
    -------
    Path of the written file.
    """
    arr = np.asarray(labels_or_skeleton)
    if arr.dtype == np.uint8 and set(np.unique(arr).tolist()) <= {0, 255}:
        sk = arr
    else:
        sk = skeleton_from_labels(arr, background=background)
    out = Path(folder) / name / "handCorrection.tif"
    return write_tiff(out, sk, compression=None)
