"""The command line starts fast: heavy modules are imported only by the commands that need
them (benchmarks/bench_startup.py measures the times; these tests check the imports, which
do not depend on the machine's load, and a generous time bound)."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest


def _modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\n"
                          "print(' '.join(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True).stdout
    return set(out.split())


def test_help_imports_no_numerical_library():
    mods = _modules_after("from segtopo.cli import build_parser\nbuild_parser()")
    heavy = {"numpy", "scipy", "pandas", "matplotlib", "skimage", "cv2", "tifffile",
             "networkx", "dask"}
    assert not heavy & mods, sorted(heavy & mods)


def test_model_json_needs_numpy_only():
    mods = _modules_after(
        "import contextlib, io\nfrom segtopo.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    main(['model', 'proliferation', '--steady-state', '--json'])")
    assert "numpy" in mods
    # scipy.linalg alone costs 0.3 s to import: the spectra come from numpy.linalg
    for m in ("pandas", "matplotlib", "skimage", "cv2", "tifffile", "networkx",
              "scipy.linalg", "scipy.stats", "scipy.integrate", "scipy.optimize", "scipy.special",
              "scipy.ndimage"):
        assert m not in mods, m


def _best(cmd, n=3):
    best = float("inf")
    for _ in range(n):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        best = min(best, time.perf_counter() - t0)
    return best


@pytest.mark.slow
def test_help_starts_within_a_few_times_a_bare_python():
    bare = _best([sys.executable, "-c", "pass"])
    helped = _best([sys.executable, "-m", "segtopo", "--help"])
    assert helped < max(10 * bare, 1.5), (helped, bare)
