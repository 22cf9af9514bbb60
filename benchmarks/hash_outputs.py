"""SHA-256 of segtopo's outputs, to show that a refactor changed no byte.

Run it before a refactor and keep the table, run it again after and compare::

    python benchmarks/hash_outputs.py -o before.json
    python benchmarks/hash_outputs.py -o after.json --compare before.json

``benchmarks/results/house_split_hashes.json`` holds the 317 hashes of the code before the
house split (issue #11), which the split reproduced; the hashes depend on the numpy, scipy,
scikit-image and OpenCV builds, so record your own reference before a refactor.

It hashes (every entry is one sha256):

* ``segment``: labels of ``segment`` on the sample images (the correction example with and
  without its mask, the hand-corrected tissue's raw image, every frame of the sample
  time-lapse, ``segment_stack`` on it with and without the temporal layer), a few option
  paths (``watershed_line``, ``resolve_vertices``, ``edge_slivers=False``, ``seeds``,
  ``mask``) on a synthetic tissue, and the cell table and CEDH of each;
* ``embryo``: ``segment`` on the embryo epidermis frames 0 and 1 of ``../shared/data``
  (skipped, and said so, when absent), their cell tables and CEDH, also with
  ``resolve_vertices`` and ``watershed_line``; ``segment_stack`` on the 16-bit wing-disc
  time-lapse with and without the temporal layer (it splits a mitotic daughter there);
* ``synthetic``: ``hexagonal_tissue``, ``voronoi_tissue``, ``render_membrane`` and a
  ``proliferating_timelapse`` (images, labels, truth tables), then ``segment_stack`` and
  ``track`` on it (tracks, divisions, T1, pairs, drift) and ``track_labels_to_dir``'s files;
* ``run``: every data file ``segtopo run pipelines/sample_images.toml`` writes (CSV, JSON,
  TIFF, text, Parquet; not figures nor the HTML report), with the JSON fields that hold
  times, paths, hosts or code versions removed;
* ``models``: every call a test of ``tests/test_models*.py``, ``test_compare.py`` and
  ``test_cli_model.py`` makes to a public function of ``segtopo.models`` or
  ``segtopo.compare`` (the tests are run in-process with a recording plugin; the result's
  wall-clock ``elapsed`` is left out), plus the steady state and an evolution of every
  registered model with its defaults;
* ``vertex``: vertex-model runs (a growing sheet, a T1 tissue, a noisy sheet with triangles
  and a T2 threshold, random division axes): the whole ``SimulationResult`` and its tables.

Arrays are hashed as dtype, shape and raw bytes; floats as ``float.hex``; tables as CSV
text with every float written in full (``repr``). Nothing here depends on timing, paths or
the number of workers.
"""

from __future__ import annotations

import argparse
import hashlib
import io as _io
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_images"
EMBRYO = ROOT.parent / "shared" / "data" / "embryo_epidermis" / "image_data"
WING = ROOT.parent / "shared" / "data" / "wing_disc_16bit_timelapse"
_VOLATILE = ("time", "elapsed", "seconds", "duration", "path", "host", "version", "date",
             "created", "started", "finished", "pid", "python", "platform", "cwd", "user",
             "workers", "timings", "code")


# --------------------------------------------------------------------------------------
# canonical bytes


def _canon(obj) -> str:
    """A deterministic text for arrays, tables, scalars and containers of them."""
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        if a.dtype == object:
            return "object" + repr(a.shape) + "[" + ",".join(_canon(x) for x in a.ravel()) + "]"
        return f"{a.dtype.str}{a.shape}:{hashlib.sha256(a.tobytes()).hexdigest()}"
    if isinstance(obj, pd.DataFrame):
        buf = _io.StringIO()
        obj.to_csv(buf, float_format=None)
        return "df" + repr(list(obj.dtypes.astype(str))) + buf.getvalue()
    if isinstance(obj, pd.Series):
        return _canon(obj.to_frame())
    if isinstance(obj, float | np.floating):
        return "f" + float(obj).hex()
    if isinstance(obj, bool | np.bool_):
        return "b" + str(bool(obj))
    if isinstance(obj, int | np.integer):
        return "i" + str(int(obj))
    if isinstance(obj, dict):
        return "{" + ",".join(f"{k!r}:{_canon(v)}" for k, v in sorted(obj.items(),
                                                                       key=lambda kv: str(kv[0])))
    if isinstance(obj, list | tuple):
        return type(obj).__name__ + "[" + ",".join(_canon(x) for x in obj) + "]"
    if hasattr(obj, "_asdict"):  # NamedTuple results
        return type(obj).__name__ + _canon(obj._asdict())
    if hasattr(obj, "__dataclass_fields__"):
        return type(obj).__name__ + _canon({k: getattr(obj, k) for k in obj.__dataclass_fields__})
    return type(obj).__name__ + ":" + repr(obj)


def _sha(obj) -> str:
    return hashlib.sha256(_canon(obj).encode()).hexdigest()


def _strip_volatile(obj):
    if isinstance(obj, dict):
        return {k: _strip_volatile(v) for k, v in obj.items()
                if not any(w in str(k).lower() for w in _VOLATILE)}
    if isinstance(obj, list):
        return [_strip_volatile(x) for x in obj]
    return obj


def _file_hash(path: Path) -> str:
    if path.suffix == ".json":
        data = _strip_volatile(json.loads(path.read_text()))
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()
    if path.suffix in (".tif", ".tiff"):  # pixels and shape, not the writer's metadata
        import tifffile

        return _sha(tifffile.imread(path))
    if path.suffix == ".parquet":
        return _sha(pd.read_parquet(path))
    return hashlib.sha256(path.read_bytes()).hexdigest()


# --------------------------------------------------------------------------------------
# the families


def _labels_family(out: dict, key: str, labels, *, background: int = 0):
    from segtopo import stats, topology

    out[key + "/labels"] = _sha(labels)
    cells = topology.cell_table(labels, background=background)
    out[key + "/cells"] = _sha(cells)
    out[key + "/cedh"] = _sha(stats.cedh(cells))


def hash_segment(out: dict):
    import tifffile

    from segtopo import io, synthetic
    from segtopo.segment import estimate_cell_diameter, segment, segment_stack

    ce = SAMPLES / "correction_example"
    raw = io.read_image(ce / "raw.tif")
    corr = tifffile.imread(ce / "correction.tif")
    _labels_family(out, "segment/correction_example/plain", segment(raw))
    _labels_family(out, "segment/correction_example/corrected", segment(raw, correction=corr))
    tissue = io.read_image(SAMPLES / "hand_corrected" / "tissue.tif")
    out["segment/hand_corrected/diameter"] = _sha(estimate_cell_diameter(tissue))
    _labels_family(out, "segment/hand_corrected/raw", segment(tissue))
    movie = tifffile.imread(SAMPLES / "timelapse" / "membrane.tif")
    for t, frame in enumerate(movie):
        _labels_family(out, f"segment/timelapse/frame{t}", segment(frame))
    out["segment/timelapse/stack_temporal"] = _sha(list(segment_stack(movie)))
    out["segment/timelapse/stack_plain"] = _sha(list(segment_stack(movie, temporal=False)))

    tis = synthetic.voronoi_tissue((180, 230), cell_diameter=20, seed=11)
    img = synthetic.render_membrane(tis.labels, seed=11)
    seeds = np.zeros(tis.labels.shape, np.int32)
    cy, cx = tis.truth["y"].round().astype(int), tis.truth["x"].round().astype(int)
    seeds[cy.to_numpy(), cx.to_numpy()] = np.arange(1, len(cy) + 1)
    mask = np.zeros(tis.labels.shape, bool)
    mask[10:170, 15:200] = True
    variants = {
        "default": {},
        "lines": {"watershed_line": True},
        "vertices": {"resolve_vertices": True},
        "no_slivers": {"edge_slivers": False, "edge_fragments": 0.0},
        "seeds": {"seeds": seeds},
        "mask": {"mask": mask},
        "invert": {"invert": True, "h": 0.3, "merge_threshold": 0.1},
        "microns": {"pixel_size": 0.25, "cell_diameter": 5.0, "min_area": 3.0},
    }
    for name, kw in variants.items():
        image = (img.max() - img) if kw.get("invert") else img
        _labels_family(out, f"segment/synthetic/{name}", segment(image, cell_diameter=20, **kw)
                       if "cell_diameter" not in kw else segment(image, **kw))


def hash_embryo(out: dict):
    from segtopo import io
    from segtopo.segment import segment, segment_stack

    for t in (0, 1):
        path = EMBRYO / f"CropStack2000{t}.tif"
        if not path.is_file():
            out[f"embryo/frame{t}"] = "absent"
            continue
        image = io.read_image(path)
        _labels_family(out, f"embryo/frame{t}", segment(image))
        _labels_family(out, f"embryo/frame{t}/vertices_lines",
                       segment(image, resolve_vertices=True, watershed_line=True))
    wing = WING / "derived_ProjIm_TYX.tif"
    if not wing.is_file():
        out["embryo/wing_disc_16bit"] = "absent"
        return
    import tifffile

    movie = tifffile.imread(wing)  # a cell rounds up and divides: the temporal layer splits
    out["embryo/wing_disc_16bit/stack_temporal"] = _sha(list(segment_stack(movie)))
    out["embryo/wing_disc_16bit/stack_plain"] = _sha(list(segment_stack(movie, temporal=False)))


def hash_synthetic(out: dict, tmp: Path):
    from segtopo import synthetic
    from segtopo.segment import segment_stack
    from segtopo.track import find_t1, track, track_labels_to_dir

    hexa = synthetic.hexagonal_tissue((150, 190), cell_diameter=18)
    out["synthetic/hexagonal"] = _sha(hexa)
    vor = synthetic.voronoi_tissue((160, 210), cell_diameter=22, relax=2, seed=5)
    out["synthetic/voronoi"] = _sha(vor)
    for dtype in (np.uint8, np.uint16, np.float32):
        out[f"synthetic/render/{np.dtype(dtype).name}"] = _sha(
            synthetic.render_membrane(vor.labels, seed=5, dtype=dtype))
    out["synthetic/score"] = _sha(synthetic.score_polygon_classes(vor.labels, vor))
    m = synthetic.proliferating_timelapse((220, 260), n_frames=7, cell_diameter=24,
                                          sigma_A=0.004, sigma_lambda=0.4, drift=(0.4, -0.6),
                                          motility=0.5, seed=9)
    out["synthetic/timelapse"] = _sha(m)
    out["synthetic/timelapse/track_id_frames"] = _sha(list(m.track_id_frames()))
    labels = list(segment_stack(m.images))
    out["synthetic/timelapse/segment_stack"] = _sha(labels)
    res = track(labels)
    out["synthetic/timelapse/track"] = _sha(res)
    out["synthetic/timelapse/track_truth"] = _sha(track(m.labels, persistence=1))
    out["synthetic/timelapse/find_t1"] = _sha(find_t1(res.tracks, res.pairs, persistence=3)
                                              if hasattr(res, "pairs") else None)
    d = tmp / "tracked"
    track_labels_to_dir(iter(labels), d, n_frames=len(labels), frame_interval=120.0,
                        figures=False, pixel_size=0.25)
    for f in sorted(d.rglob("*")):
        if f.is_file() and f.suffix not in (".png", ".svg", ".html"):
            out[f"synthetic/track_labels_to_dir/{f.relative_to(d)}"] = _file_hash(f)


def hash_run(out: dict, tmp: Path):
    exe = Path(sys.executable).with_name("segtopo")
    d = tmp / "run"
    cmd = [str(exe), "run", str(ROOT / "pipelines" / "sample_images.toml"), "-o", str(d)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    out["run/exit_code"] = str(proc.returncode)
    for f in sorted(d.rglob("*")):
        rel = f.relative_to(d).as_posix()
        if (not f.is_file() or f.suffix in (".png", ".svg", ".html", ".pdf", ".lock")
                or "manifest" in f.name or "timing" in f.name or "/.cache" in "/" + rel):
            continue
        out[f"run/{rel}"] = _file_hash(f)


class _Recorder:
    """Pytest plugin: record what tests get from the public functions of models / compare."""

    def __init__(self, modules):
        self.modules = modules
        self.records: dict[str, list[str]] = {}
        self.current = None
        self.tests = str(ROOT / "tests")

    def pytest_configure(self, config):
        for mod in self.modules:
            for name in mod.__all__:
                fn = getattr(mod, name)
                if callable(fn) and not isinstance(fn, type):
                    setattr(mod, name, self._wrap(mod.__name__, name, fn))

    def _wrap(self, modname, name, fn):
        rec = self

        def wrapper(*args, **kwargs):
            caller = sys._getframe(1).f_code.co_filename
            if rec.current is None or not caller.startswith(rec.tests):
                return fn(*args, **kwargs)
            try:
                result = fn(*args, **kwargs)
            except Exception as e:
                rec.records.setdefault(rec.current, []).append(
                    f"{modname}.{name} raised {type(e).__name__}: {e}")
                raise
            if isinstance(result, dict) and "elapsed" in result:
                shown = {k: v for k, v in result.items() if k != "elapsed"}
            else:
                shown = result
            rec.records.setdefault(rec.current, []).append(f"{modname}.{name} {_sha(shown)}")
            return result

        wrapper.__wrapped__ = fn
        return wrapper

    def pytest_runtest_setup(self, item):
        self.current = item.nodeid

    def pytest_runtest_teardown(self, item):
        self.current = None


def hash_models(out: dict):
    import pytest

    from segtopo import compare, models

    rec = _Recorder([models, compare])
    tests = sorted(str(p) for p in (ROOT / "tests").glob("test_models*.py"))
    tests += [str(ROOT / "tests" / "test_compare.py"), str(ROOT / "tests" / "test_cli_model.py")]
    code = pytest.main([*tests, "-q", "-p", "no:cacheprovider", "-x", "--no-header"],
                       plugins=[rec])
    out["models/tests_exit_code"] = str(int(code))
    for nodeid, calls in sorted(rec.records.items()):
        out[f"models/test/{nodeid}"] = hashlib.sha256("\n".join(calls).encode()).hexdigest()
    out["models/test_calls"] = str(sum(len(c) for c in rec.records.values()))
    for fn in rec.modules:  # undo the wrappers
        for name in fn.__all__:
            f = getattr(fn, name)
            if hasattr(f, "__wrapped__"):
                setattr(fn, name, f.__wrapped__)
    for name in sorted(models.MODELS):
        r = models.solve(name)
        out[f"models/{name}/steady"] = _sha({k: v for k, v in r.items() if k != "elapsed"})
        out[f"models/{name}/table"] = _sha(models.model_table(r))
        r = models.solve(name, t=np.linspace(0, 3, 7), p0=[0.1, 0.2, 0.4, 0.2, 0.05, 0.05])
        out[f"models/{name}/evolve"] = _sha({k: v for k, v in r.items() if k != "elapsed"})


def hash_vertex(out: dict):
    from segtopo.vertex import grow, hexagonal_sheet, simulate, t1_tissue
    from segtopo.vertex.tables import simulation_tables

    runs = {
        "grow": lambda: grow(60, seed=3, check="op"),
        "t1_tissue": lambda: t1_tissue(40, n_steps=600, frame_every=50, seed=1),
        "noisy_t2": lambda: simulate(hexagonal_sheet(30), n_steps=300, frame_every=25,
                                     noise_amplitude=0.2, min_sides=3, t2_area=0.3, seed=4,
                                     dt=0.01),
        "random_axis": lambda: simulate(hexagonal_sheet(12), max_cells=30, grow=True,
                                        division_axis="random", frame_every=20, seed=5),
    }
    for name, run in runs.items():
        res = run()
        out[f"vertex/{name}/result"] = _sha(res)
        out[f"vertex/{name}/tables"] = _sha(simulation_tables(res))


FAMILIES = ("segment", "embryo", "synthetic", "run", "models", "vertex")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("-o", "--output", type=Path, help="write the hashes (JSON) here")
    p.add_argument("--compare", type=Path, help="compare with hashes written earlier")
    p.add_argument("--only", nargs="*", choices=FAMILIES, help="hash only these families")
    args = p.parse_args(argv)
    out: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for fam in args.only or FAMILIES:
            t0 = time.perf_counter()
            fn = globals()[f"hash_{fam}"]
            fn(out, Path(tmp)) if fam in ("synthetic", "run") else fn(out)
            print(f"{fam}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    if args.output:
        args.output.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    combined = hashlib.sha256(json.dumps(out, sort_keys=True).encode()).hexdigest()
    print(f"{len(out)} hashes; combined {combined}")
    if args.compare:
        ref = json.loads(args.compare.read_text())
        if args.only:
            ref = {k: v for k, v in ref.items() if k.split("/")[0] in args.only}
        diff = sorted(k for k in ref.keys() | out.keys() if ref.get(k) != out.get(k))
        for k in diff:
            print(f"DIFFERENT {k}: {ref.get(k)} -> {out.get(k)}")
        print(f"{len(ref)} reference hashes, {len(diff)} different")
        return 1 if diff else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
