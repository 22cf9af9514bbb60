"""Segmentation speed and memory: the whole image -> labels -> cell table -> CEDH path.

Targets (issue 2):

* on a 2048 x 2048 membrane image with about 10,000 cells, ``segment`` + ``cell_table`` +
  ``cedh`` takes at most 1.5 x the time of one bare ``skimage.segmentation.watershed``
  call on the same image (the reference is measured in the same run, interleaved with
  ours; the best of ``--repeat`` runs of each is kept);
* the ambiguity layer (issue 13) adds at most 10 % to that path: the cell table's
  contact-geometry flags, and with the raw image the vertex decisions of
  ``segment(..., return_vertices=True)`` plus the cell table that uses them;
* peak memory of streaming a T-frame stack through ``segment_stack`` does not grow with
  T (tracemalloc peak, T = 2 and T = 8 frames generated lazily).

The test image is a relaxed Voronoi tissue from ``segtopo.synthetic`` rendered as a noisy
membrane image (blur, uneven illumination, Poisson and read noise, uint16). Results go to
``benchmarks/results/segment.csv``.

Run: python benchmarks/bench_segment.py [--size 2048] [--cells 10000] [--repeat 2]
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np
import pandas as pd

from segtopo import segment as seg
from segtopo import stats, synthetic, topology
from segtopo._atomic import write_csv


def tissue_image(size: int, cells: int, seed: int = 0):
    diameter = float(np.sqrt(4 * size * size / (np.pi * cells)))
    t = synthetic.voronoi_tissue((size, size), cell_diameter=diameter, seed=seed)
    return synthetic.render_membrane(t.labels, seed=seed), t.labels, diameter


def full_path(image):
    labels = seg.segment(image)
    cells = topology.cell_table(labels)
    table = stats.cedh(cells)
    return labels, cells, table


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def stack_peak(frames: int, shape=(512, 640), seed: int = 1) -> float:
    """tracemalloc peak (MB) of streaming ``frames`` generated frames through the path."""
    t = synthetic.voronoi_tissue(shape, cell_diameter=22.0, seed=seed)

    def gen():
        for i in range(frames):
            yield synthetic.render_membrane(t.labels, seed=seed + i)

    tracemalloc.start()
    tracemalloc.reset_peak()
    n = 0
    for labels in seg.segment_stack(gen()):
        cells = topology.cell_table(labels, frame=n)
        stats.cedh(cells)
        n += 1
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert n == frames
    return peak / 2**20


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--cells", type=int, default=10000)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args(argv)
    from skimage.segmentation import watershed

    t0 = time.perf_counter()
    image, truth, diameter = tissue_image(args.size, args.cells)
    print(f"test image {image.shape} {image.dtype}: {truth.max()} true cells, "
          f"diameter {diameter:.1f} px (made in {time.perf_counter() - t0:.1f} s)")

    ref_times, our_times = [], []
    for _ in range(args.repeat):  # interleaved, so machine load hits both alike
        dt, _ = timed(lambda: watershed(image))
        ref_times.append(dt)
        dt, (labels, cells, table) = timed(lambda: full_path(image))
        our_times.append(dt)
    t_ref, t_ours = min(ref_times), min(our_times)
    # where our time goes (one more run, piece by piece)
    t_seg, labels = timed(lambda: seg.segment(image))
    t_table, cells = timed(lambda: topology.cell_table(labels))
    t_cedh, _ = timed(lambda: stats.cedh(cells))
    # the ambiguity layer (issue 13): the cell table with and without it, best of 3 each
    t_plain = min(timed(lambda: topology.cell_table(labels, ambiguity_contact=0))[0]
                  for _ in range(3))
    t_amb = min(timed(lambda: topology.cell_table(labels))[0] for _ in range(3))
    # ... and its raw-image part: the vertex decisions segment(..., return_vertices=True)
    # adds, and the cell table that uses them (what `segtopo segment` + `measure` run)
    from segtopo.segment.frame import _label_diameter
    from segtopo.segment.vertices import _vertex_decisions

    raw = image.astype(np.float32)
    t_vert, vertices = min((timed(lambda: _vertex_decisions(labels, raw,
                                                            _label_diameter(labels)))
                            for _ in range(3)), key=lambda r: r[0])
    t_amb_raw = min(timed(lambda: topology.cell_table(labels, vertices=vertices))[0]
                    for _ in range(3))
    amb_share = (t_amb - t_plain) / (t_ours - t_amb + t_plain)
    raw_share = (t_amb_raw - t_plain + t_vert) / (t_ours - t_amb + t_plain)
    ratio = t_ours / t_ref
    print(f"skimage watershed(image), bare : {t_ref:6.2f} s")
    print(f"segment + cell_table + cedh    : {t_ours:6.2f} s  -> ratio {ratio:.2f} "
          f"(target <= 1.2, issue 13)")
    print(f"  segment {t_seg:.2f} s, cell_table {t_table:.2f} s, cedh {t_cedh:.3f} s; "
          f"{labels.max()} cells found")
    print(f"ambiguity layer: cell_table {t_amb:.3f} s with it, {t_plain:.3f} s without "
          f"-> +{100 * amb_share:.1f} % of the path without it (target <= 10 %); "
          f"{int(cells.ambiguous_vertex.sum())} cells flagged")
    n_raw = int(topology.cell_table(labels, vertices=vertices).ambiguous_vertex.sum())
    print(f"raw-image vertex decisions: {t_vert:.3f} s for {len(vertices)} vertices, cell_table "
          f"with them {t_amb_raw:.3f} s -> the layer adds +{100 * raw_share:.1f} % "
          f"(target <= 10 %); {n_raw} cells flagged")

    peaks = {t: stack_peak(t) for t in (2, 8)}
    growth = peaks[8] / peaks[2]
    print(f"segment_stack peak memory: T=2 {peaks[2]:.1f} MB, T=8 {peaks[8]:.1f} MB "
          f"-> ratio {growth:.2f} (target: does not grow, ~1.0)")

    rows = [
        ("watershed_bare_s", t_ref),
        ("full_path_s", t_ours),
        ("ratio_full_path_over_watershed", ratio),
        ("segment_s", t_seg),
        ("cell_table_s", t_table),
        ("cedh_s", t_cedh),
        ("cell_table_without_ambiguity_s", t_plain),
        ("ambiguity_share_of_path", amb_share),
        ("vertex_decisions_s", t_vert),
        ("ambiguity_raw_share_of_path", raw_share),
        ("cells_found", float(labels.max())),
        ("cells_true", float(truth.max())),
        ("stack_peak_T2_MB", peaks[2]),
        ("stack_peak_T8_MB", peaks[8]),
        ("stack_peak_ratio_T8_over_T2", growth),
    ]
    out = write_csv("benchmarks/results/segment.csv",
                    pd.DataFrame(rows, columns=["quantity", "value"]))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
