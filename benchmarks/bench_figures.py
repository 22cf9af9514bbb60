"""The figures' share of the main job: ``segtopo run pipelines/sample_images.toml``, fresh.

    python benchmarks/bench_figures.py [--repeats 3] [--baseline PATH]

Runs the README's main job as a user would (a fresh process, a fresh output folder, no
cache) ``--repeats`` times and prints, from each run's manifest, the seconds of the figure
stages (every stack's plus the batch's) against the run's wall time, and against the sum
of all stage times (independent of how the workers overlapped). With ``--baseline`` (a
checkout of an earlier segtopo, e.g. ``git worktree add /tmp/base <commit>``) the two are
run alternately in the same session, so machine load weighs on both alike.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_once(code: Path, out: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(code)}
    subprocess.run([sys.executable, "-m", "segtopo", "run", "pipelines/sample_images.toml",
                    "-o", str(out)], cwd=code, env=env, check=True, capture_output=True)
    m = json.loads((out / "manifest.json").read_text())
    stages = [(k, s) for r in m["stacks"].values() for k, s in r["stages"].items()]
    stages += list(m["summary"].items())
    figures = sum(s["seconds"] for k, s in stages if k == "figures")
    total = sum(s["seconds"] for _, s in stages)
    return {"figures": figures, "wall": m["seconds"], "stages": total}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline", type=Path, default=None)
    args = ap.parse_args()
    codes = {"this": ROOT}
    if args.baseline:
        codes = {"baseline": args.baseline.resolve(), "this": ROOT}
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    rows = {k: [] for k in codes}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            for name, code in codes.items():
                r = run_once(code, Path(tmp) / f"{name}{i}")
                rows[name].append(r)
                print(f"{name:8s} run {i + 1}: figures {r['figures']:.2f} s of {r['wall']:.2f} s "
                      f"({100 * r['figures'] / r['wall']:.0f} % of the wall time, "
                      f"{100 * r['figures'] / r['stages']:.0f} % of all stage time)")
    for name, rs in rows.items():
        share = [r["figures"] / r["wall"] for r in rs]
        print(f"{name:8s} median {100 * statistics.median(share):.0f} % of the run "
              f"(best {100 * min(share):.0f} %, worst {100 * max(share):.0f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
