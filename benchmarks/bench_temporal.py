"""Cost of the temporal layer of ``segment_stack``: time and peak memory against frame by frame.

Run: python benchmarks/bench_temporal.py [n_frames]

The embryo epidermis frames (327 x 511 px; from ../shared/data, or a synthetic movie of the
same size when absent) are segmented by ``segment_stack(frames, temporal=True)`` (the
default: cells in mitosis followed, daughters merged with a neighbour split back;
corrections carried forward) and by ``temporal=False`` (each frame on its own, exactly
``segment``), alternately, best of 3 each, in one run. Peak memory (tracemalloc) is compared
for the first 4 frames and for all of them: a streamed stack holds a window of frames, so
it must not grow with the number of frames. Prints the ratios.
"""

from __future__ import annotations

import sys
import time
import tracemalloc
from pathlib import Path

from segtopo.segment import segment_stack

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "embryo_epidermis"


def _frames(n):
    files = sorted((DATA / "image_data").glob("CropStack*.tif"))
    if files:
        import tifffile

        return [tifffile.imread(f) for f in files[:n]]
    from segtopo import synthetic

    return list(synthetic.proliferating_timelapse((327, 511), n_frames=n, seed=0).images)


def _run(frames, temporal):
    for _ in segment_stack(iter(frames), temporal=temporal):
        pass


def _peak(frames, temporal):
    tracemalloc.start()
    _run(frames, temporal)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


def main(n_frames=21):
    frames = _frames(n_frames)
    times = {True: [], False: []}
    for _ in range(3):
        for temporal in (False, True):
            t0 = time.perf_counter()
            _run(frames, temporal)
            times[temporal].append(time.perf_counter() - t0)
    ratio = min(times[True]) / min(times[False])
    print(f"{len(frames)} frames: temporal {min(times[True]):.1f} s, frame by frame "
          f"{min(times[False]):.1f} s: ratio {ratio:.2f} (target <= 1.3)")
    short, full = _peak(frames[:4], True), _peak(frames, True)
    print(f"peak memory, temporal: {short:.1f} MB for 4 frames, {full:.1f} MB for "
          f"{len(frames)}: ratio {full / short:.2f} (flat in the number of frames)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 21)
