"""Coverage of lambda: is the fitted exponent within 2 standard errors of the truth?

Run: python benchmarks/bench_sigma_coverage.py [--no-images]

For 10 seeds, a synthetic proliferating movie (``synthetic.proliferating_timelapse``, 300 x 360
px, 12 frames, sigma_n = 0.002 exp(0.4 n) per frame) is tracked (from its ground-truth labels,
and from its rendered noisy images segmented by ``segtopo.segment``), sigma_n is tabulated and
fitted (``stats.sigma_table`` / ``stats.fit_sigma``). Reference in the same run: the fit on
the ground-truth tracks. Prints the coverage (how many seeds have |lambda - truth| <= 2 SE)
and writes ``benchmarks/results/sigma_coverage.csv``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pandas as pd

from segtopo import stats, synthetic
from segtopo._atomic import write_csv
from segtopo.track import track


def fit(tracks, divisions):
    return stats.fit_sigma(stats.sigma_table(tracks, divisions))


def main(images=True, seeds=range(10)):
    rows = []
    t0 = time.perf_counter()
    for seed in seeds:
        m = synthetic.proliferating_timelapse((300, 360), n_frames=12, seed=seed, render=images)
        lam = m.law["lambda"]
        sources = {"truth": (m.tracks, m.divisions)}
        res = track(m.labels)
        sources["tracked_labels"] = (res.tracks, res.divisions)
        if images:
            from segtopo.segment import segment_stack

            res_img = track(segment_stack(m.images))
            sources["tracked_images"] = (res_img.tracks, res_img.divisions)
        for name, (tr, dv) in sources.items():
            f = fit(tr, dv)
            rows.append({"seed": seed, "source": name, "lambda_true": lam, "lambda": f["lambda"],
                         "lambda_se": f["lambda_se"], "divisions": f["n_divisions"],
                         "z": (f["lambda"] - lam) / f["lambda_se"],
                         "covered": abs(f["lambda"] - lam) <= 2 * f["lambda_se"]})
    table = pd.DataFrame(rows)
    for name, g in table.groupby("source", sort=False):
        print(f"{name:15s}: lambda within 2 SE of {g['lambda_true'].iloc[0]} for "
              f"{int(g['covered'].sum())}/{len(g)} seeds; mean lambda {g['lambda'].mean():.3f}, "
              f"mean SE {g['lambda_se'].mean():.3f}, mean z {g['z'].mean():+.2f}, "
              f"divisions per movie {g['divisions'].mean():.0f}")
    print(f"({time.perf_counter() - t0:.0f} s)")
    out = Path(__file__).resolve().parent / "results" / "sigma_coverage.csv"
    write_csv(out, table)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(images="--no-images" not in sys.argv)
