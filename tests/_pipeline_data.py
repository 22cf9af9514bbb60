"""Tiny synthetic inputs for the pipeline, report and ``segtopo run`` tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import tifffile

from segtopo import synthetic

SHAPE = (84, 110)  # never square
DIAMETER = 16.0


def raw_image(path: Path, seed: int) -> Path:
    """A rendered membrane image of a seeded Voronoi tissue (uint16)."""
    t = synthetic.voronoi_tissue(SHAPE, cell_diameter=DIAMETER, seed=seed)
    tifffile.imwrite(path, synthetic.render_membrane(t.labels, seed=seed))
    return path


def label_image(path: Path, seed: int) -> Path:
    """The ground-truth labels of a seeded Voronoi tissue (uint16)."""
    t = synthetic.voronoi_tissue(SHAPE, cell_diameter=DIAMETER, seed=seed)
    tifffile.imwrite(path, t.labels.astype(np.uint16))
    return path


def raw_timelapse(path: Path, seed: int, n_frames: int = 3) -> Path:
    """A rendered proliferating time-lapse (T, Y, X) with divisions."""
    tl = synthetic.proliferating_timelapse(SHAPE, n_frames=n_frames, cell_diameter=DIAMETER,
                                           sigma_A=0.03, seed=seed)
    tifffile.imwrite(path, tl.images, photometric="minisblack", metadata={"axes": "TYX"})
    return path


def batch(folder: Path, *, n_images: int = 6, n_timelapses: int = 2, figures: bool = False) -> Path:
    """Write a batch of raw images and time-lapses plus its scene file; return the scene."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "images").mkdir(exist_ok=True)
    for i in range(n_images):
        raw_image(folder / "images" / f"img{i:02d}.tif", seed=i)
    if n_timelapses:
        (folder / "movies").mkdir(exist_ok=True)
        for i in range(n_timelapses):
            raw_timelapse(folder / "movies" / f"movie{i}.tif", seed=100 + i)
    text = f"""
[scene]
name = "test batch"
SKIP

[[inputs]]
path = "images/*.tif"
kind = "raw"

[segment]
cell_diameter = {DIAMETER}

[cedh]
classes = [4, 9]

[models]
names = ["proliferation", "gibson"]
"""
    if n_timelapses:
        text += '\n[[inputs]]\npath = "movies/*.tif"\nkind = "raw"\nframe_interval = 600.0\n'
    text = text.replace("SKIP", "" if figures else 'skip = ["figures"]')
    scene = folder / "scene.toml"
    scene.write_text(text)
    return scene


def result_files(outdir: Path) -> dict[str, bytes]:
    """Every result file of a run (not the manifest, report, cache records or lock)."""
    out = {}
    for p in sorted(outdir.rglob("*")):
        rel = p.relative_to(outdir).as_posix()
        if not p.is_file() or rel in ("manifest.json", "report.html", ".segtopo.lock",
                                              ".segtopo.workers.lock"):
            continue
        if "/.cache/" in f"/{rel}":
            continue
        out[rel] = p.read_bytes()
    return out
