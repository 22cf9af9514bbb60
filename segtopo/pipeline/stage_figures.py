"""The ``figures`` stage of a stack: the overlay and the time-lapse animation (Pillow)."""

from __future__ import annotations

import contextlib
import itertools
import os
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._atomic import write_bytes
from segtopo._validate import InputError
from segtopo.pipeline.plan import Stack
from segtopo.pipeline.stack_files import (
    _iter_raw_frames,
    _label_pages,
    _labels_path,
    _read_frame,
)
from segtopo.pipeline.stage_tables import _read_cells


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


def _for_plot(cedh: pd.DataFrame) -> pd.DataFrame:
    """A CEDH table whose intervals contain the fraction exactly (rounding at 0 and 1)."""
    f = cedh[C.FRACTION]
    return cedh.assign(**{C.CI_LOW: np.fmin(cedh[C.CI_LOW], f),
                          C.CI_HIGH: np.fmax(cedh[C.CI_HIGH], f)})


def _run_figures(stack: Stack, folder: Path, kw: dict, pool=None) -> list[str]:
    """The pixel figures of a stack (overlay, time-lapse animation), drawn with Pillow.

    Its charts (cedh.png, sigma.png, a_n.png) are drawn by the batch's figure stage in the
    main process (:func:`segtopo.pipeline.summary.stack_charts`), so that matplotlib is
    imported once per run rather than once per worker. With ``pool`` (a frame-parallel
    run), the overlay and the animation's pictures, in one part per worker, are drawn on
    the workers (:func:`figure_part`) and written here: the same bytes.
    """
    from segtopo.figures import overlay as FO
    from segtopo.pipeline import frames as F

    frame = int(kw.get("frame", 0))
    frame = min(max(frame, 0), stack.n_frames - 1)
    parts = [{"part": "overlay", "frame": frame}]
    animate = stack.n_frames >= 2 and (folder / "tracks.csv").is_file()
    if animate:
        shown = FO.timelapse_frames(stack.n_frames)
        n = 1 if pool is None else max(1, pool[1] // F.IN_FLIGHT)  # the number of workers
        for chunk in np.array_split(np.arange(len(shown)), min(n, len(shown))):
            parts.append({"part": "pictures", "frames": [shown[i] for i in chunk],
                          "since": shown[chunk[0] - 1] if chunk[0] > 0 else -1})
    tasks = [{**part, "stack": stack, "folder": os.fspath(folder)} for part in parts]
    submit = None if pool is None else pool[0]
    if submit is None:  # every part here: the cell table read once
        cells = _read_cells(folder)
        tasks = [{**task, "cells": cells} for task in tasks]
    drawn = list(F.ordered(submit, figure_part, tasks, in_flight=len(tasks)))
    write_bytes(folder / "overlay.png", drawn[0])
    if not animate:
        return ["overlay.png"]
    FO.save_gif(folder / "timelapse.gif", [pic for pics in drawn[1:] for pic in pics],
                divisions=pd.read_csv(folder / "divisions.csv"),
                t1=pd.read_csv(folder / "t1.csv"))
    return ["overlay.png", "timelapse.gif"]


def figure_part(task: dict):
    """A part of a stack's figures, drawn from its outputs in ``folder``; may run on a worker.

    ``part``: "overlay" (the PNG bytes of the overlay of ``frame``) or "pictures" (the
    animation's pictures of ``frames``, :func:`segtopo.figures.overlay.timelapse_pictures`,
    ``since`` the frame drawn before them).
    """
    from segtopo.figures import overlay as FO
    from segtopo.pipeline import frames as F

    F._one_opencv_thread()
    stack, folder = task["stack"], Path(task["folder"])
    cells = task["cells"] if "cells" in task else _read_cells(folder)
    if task["part"] == "overlay":
        frame = task["frame"]
        return FO.overlay_png(_first_raw_frame(stack, frame), _read_frame(folder, frame),
                              cells[cells[C.FRAME] == frame],
                              title=f"{stack.name}, frame {frame}", pixel_size=stack.pixel_size)
    frames = zip(task["frames"], itertools.repeat(None),
                 _label_pages(_labels_path(folder), at=task["frames"]))
    return FO.timelapse_pictures(  # flat colours: no raw read
        frames, cells, tracks=pd.read_csv(folder / "tracks.csv"),
        divisions=pd.read_csv(folder / "divisions.csv"), t1=pd.read_csv(folder / "t1.csv"),
        pixel_size=stack.pixel_size, frame_interval=stack.frame_interval,
        n_frames=stack.n_frames, name=stack.name, since=task["since"])
