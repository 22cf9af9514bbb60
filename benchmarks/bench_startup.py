"""Start-up time of the command line, as ratios to `python -c pass` timed in the same run.

    python benchmarks/bench_startup.py [--repeat 7]

Prints, best of N runs each: `python -c pass`, `segtopo --help`, `segtopo model
proliferation --steady-state --json`, and what each imports that costs most
(`python -X importtime`). Targets (issue #14): --help <= 0.3 s, model <= 0.6 s.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

COMMANDS = {
    "python -c pass": [sys.executable, "-c", "pass"],
    "segtopo --help": [sys.executable, "-m", "segtopo", "--help"],
    "segtopo model ... --json": [sys.executable, "-m", "segtopo", "model", "proliferation",
                                 "--steady-state", "--json"],
}
TARGETS = {"segtopo --help": 0.3, "segtopo model ... --json": 0.6}


def best_time(cmd, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        best = min(best, time.perf_counter() - t0)
    return best


def heaviest_imports(cmd, n=6):
    """Per package, its costliest single import (ms, cumulative), from -X importtime."""
    proc = subprocess.run([cmd[0], "-X", "importtime", *cmd[1:]], capture_output=True,
                          text=True)
    cost = {}
    for line in proc.stderr.splitlines():
        if not line.startswith("import time:") or line.count("|") != 2:
            continue
        _, cumulative, name = (part.strip() for part in line[12:].split("|"))
        if not cumulative.isdigit():
            continue
        top = name.split(".")[0]
        if top in ("site", "encodings") or top.startswith("_"):
            continue
        if int(cumulative) > cost.get(top, (0, ""))[0]:
            cost[top] = (int(cumulative), name)
    ranked = sorted(cost.values(), key=lambda v: -v[0])[:n]
    return [(name, us) for us, name in ranked]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    env_note = f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)"
    times = {name: best_time(cmd, args.repeat) for name, cmd in COMMANDS.items()}
    base = times["python -c pass"]
    print(f"start-up, best of {args.repeat} {env_note}")
    for name, t in times.items():
        target = TARGETS.get(name)
        mark = ""
        if target is not None:
            mark = f"  target <= {target} s: {'met' if t <= target else 'NOT met'}"
        print(f"{name:28s} {t:6.3f} s  {t / base:5.1f} x python -c pass{mark}")
    for name in TARGETS:
        heavy = ", ".join(f"{k} {v / 1e3:.0f} ms" for k, v in heaviest_imports(COMMANDS[name]))
        print(f"imports of {name}: {heavy}")


if __name__ == "__main__":
    main()
