"""A stack's files: raw frames and input labels read; its labels output written and read.

Used by the stage runners (``stage_segment``, ``stage_tables``, ``stage_figures``) and by
the frame workers (:mod:`segtopo.pipeline.frames`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from segtopo._atomic import atomic_path, write_bytes
from segtopo._validate import InputError
from segtopo.pipeline.plan import Stack


def _iter_raw_frames(stack: Stack) -> Iterator[np.ndarray]:
    from segtopo import io, ngff

    for src in stack.sources:
        read = ngff.iter_frames if ngff.is_zarr(src) else io.iter_frames
        yield from read(src, axes=stack.axes, projection=stack.projection,
                        channel=stack.channel)


def _iter_input_labels(stack: Stack) -> Iterator[np.ndarray]:
    from segtopo import io

    if stack.kind == "tissue_analyzer":
        yield io.read_tissue_analyzer(Path(stack.sources[0]).parent)
        return
    from segtopo import ngff

    for src in stack.sources:
        read = ngff.iter_label_frames if ngff.is_zarr(src) else io.iter_label_frames
        yield from read(src, axes=stack.axes)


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


_LABEL_FILES = {"tiff": "labels.tif", "zarr": "labels.ome.zarr"}
"""The labels output of a stack, by ``labels_format``."""

_VERTEX_SIDECAR = "labels.vertices.json"
"""The vertex decisions of a single raw image whose labels are ``labels.ome.zarr`` (a TIFF
carries them in its tag ``io.VERTEX_TAG``; the store has no place read by other tools)."""


def _write_label_stack(path: Path, frames: Iterable[np.ndarray], *, n_frames: int, shape,
                       dtype=np.uint16, stack: Stack | None = None, vertices=None) -> None:
    """Stream label frames into one compressed TIFF (one page per frame), atomically.

    A ``path`` ending in ``.zarr`` is written as an OME-Zarr label image instead
    (:func:`segtopo.ngff.write_labels`, with the stack's pixel size and frame interval).
    ``vertices``: the vertex decisions of a single image (one frame), stored as
    ``segtopo segment`` stores them (the TIFF tag ``io.VERTEX_TAG``; beside a store, the
    sidecar :data:`_VERTEX_SIDECAR`) and read back by :func:`_vertex_decisions`.
    """
    import tifffile

    from segtopo import io

    if vertices is not None and n_frames != 1:
        raise ValueError("vertex decisions are stored with a single image only")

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

    if path.name.endswith(".zarr"):
        from segtopo import ngff

        image = stack.sources[0] if stack and stack.kind == "raw" and len(stack.sources) == 1 \
            and ngff.is_zarr(stack.sources[0]) else None
        ngff.write_labels(path, pages(), n_frames=n_frames, shape=shape, dtype=dtype,
                          pixel_size=stack.pixel_size if stack else None,
                          frame_interval=stack.frame_interval if stack else None, image=image)
        if vertices is not None:
            write_bytes(path.parent / _VERTEX_SIDECAR,
                        io.vertex_decisions_json(vertices).encode())
        return
    full = (n_frames, *shape) if n_frames > 1 else tuple(shape)
    axes = "TYX" if n_frames > 1 else "YX"
    key = f"segtopo labels {stack.name if stack else path.name} {full} {np.dtype(dtype)}"
    meta = io.ome_label_metadata(axes, stack.pixel_size if stack else None,  # an OME-TIFF,
                                 stack.frame_interval if stack else None, key)  # compressed
    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, pages(), shape=full, dtype=dtype, compression="zlib",
                         photometric="minisblack", ome=True, metadata=meta,
                         extratags=io._vertex_tags(vertices))


def _vertex_decisions(path: Path):
    """The vertex decisions stored with a labels output (:func:`_write_label_stack`), or None."""
    if not path.name.endswith(".zarr"):
        from segtopo import io

        return io.read_vertex_decisions(path)
    side = path.parent / _VERTEX_SIDECAR
    if not side.is_file():
        return None
    from segtopo import io

    return io.vertex_decisions_from_json(side.read_text())


def _labels_path(folder: Path) -> Path:
    """The labels output of a stack folder: ``labels.tif``, or ``labels.ome.zarr``."""
    zarr = folder / _LABEL_FILES["zarr"]
    return zarr if zarr.is_dir() and not (folder / _LABEL_FILES["tiff"]).is_file() \
        else folder / _LABEL_FILES["tiff"]


def _label_pages(path, start: int = 0, stop: int | None = None, *,
                 at: Iterable[int] | None = None) -> Iterator[np.ndarray]:
    """Label frames of a labels output, one at a time (int32).

    Frames ``start`` .. ``stop - 1``, or the frames ``at`` (in that order).
    """
    path = Path(path)
    if path.name.endswith(".zarr"):
        import zarr

        arr = zarr.open_group(str(path), mode="r")["0"]
        stop = arr.shape[0] if stop is None else min(stop, arr.shape[0])
        for k in range(start, stop) if at is None else at:
            yield np.asarray(arr[k]).astype(np.int32, copy=False)
        return
    import tifffile

    with tifffile.TiffFile(path) as tif:
        stop = len(tif.pages) if stop is None else min(stop, len(tif.pages))
        for k in range(start, stop) if at is None else at:
            yield tif.pages[k].asarray().astype(np.int32, copy=False)


def _labels_frames(folder: Path) -> Iterator[np.ndarray]:
    """The label frames of a stack's labels output, one at a time."""
    yield from _label_pages(_labels_path(folder))


def _n_label_frames(path: Path) -> int:
    if path.name.endswith(".zarr"):
        import zarr

        return int(zarr.open_group(str(path), mode="r")["0"].shape[0])
    import tifffile

    with tifffile.TiffFile(path) as tif:
        return len(tif.pages)


def _read_frame(folder: Path, k: int) -> np.ndarray:
    path = _labels_path(folder)
    k = min(k, _n_label_frames(path) - 1)
    return next(_label_pages(path, k, k + 1))
