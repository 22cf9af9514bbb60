"""Coverage of lambda: is the fitted exponent within 2 standard errors of the truth?

Run: python benchmarks/bench_sigma_coverage.py [--no-images] [--few] [--rounding-flicker]
[--no-temporal] [--lookback K|auto]

``--rounding-flicker``: the movies with mitotic rounding (``mitotic_rounding=(1.4, 2, 3)``)
and junction flicker (gain in [0.4, 1] per junction and frame, 6 % faded to a tenth), as
real movies show them; ``--no-temporal`` segments them frame by frame (the baseline of the
temporal layer of ``segment_stack``). ``--lookback K`` takes each cell's class K frames
before the next one (``stats.sigma_table(lookback=K)``; default 1, the mother's last frame: a
mother that rounds up over her last frames is measured before she did with K = 4, the
movies' rounding lasting 3 frames); ``--lookback auto`` takes a rounded mother's class in
her last frame before her rounding began, found from her areas
(``stats.sigma_table(lookback="auto")``). ``--seeds A B`` runs seeds A..B-1 (default 0 10).

For 10 seeds, a synthetic proliferating movie (``synthetic.proliferating_timelapse``, 300 x 360
px, 12 frames, sigma_n = 0.002 exp(0.4 n) per frame) is tracked (from its ground-truth labels,
and from its rendered noisy images segmented by ``segtopo.segment``), sigma_n is tabulated and
fitted (``stats.sigma_table`` / ``stats.fit_sigma``). Reference in the same run: the fit on
the ground-truth tracks. Prints the coverage (how many seeds have |lambda - truth| <= 2 SE)
and writes ``benchmarks/results/sigma_coverage.csv``.

``--few`` measures how the fit behaves with few divisions, which is how the defaults of
``stats.fit_sigma(min_divisions=15, min_classes=3)`` were chosen: the division counts of the
true sigma tables of the 10 movies are thinned at random (binomial, keep-probability p from
0.02 to 0.5, 100 draws each; thinning keeps lambda and scales A), every draw is fitted with
no minimum, and the coverage of the 2-SE interval, the median and 90th-percentile error of
lambda are printed by number of divisions, for draws with divisions in >= 3 classes and in
fewer. Writes ``benchmarks/results/sigma_few.csv``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import stats, synthetic
from segtopo._atomic import write_csv
from segtopo.track import track


def fit(tracks, divisions, lookback=1):
    return stats.fit_sigma(stats.sigma_table(tracks, divisions, lookback=lookback))


ROUNDING = (1.4, 2.0, 3.0)
FLICKER = {"junction_gain": (0.4, 1.0), "junction_fade": 0.06}


def main(images=True, seeds=range(10), real=False, temporal=True, lookback=1):
    rows = []
    t0 = time.perf_counter()
    extra = {"mitotic_rounding": ROUNDING, **FLICKER} if real else {}
    for seed in seeds:
        m = synthetic.proliferating_timelapse((300, 360), n_frames=12, seed=seed, render=images,
                                              **extra)
        lam = m.law["lambda"]
        sources = {"truth": (m.tracks, m.divisions)}
        # the synthetic cells divide without rounding up: divisions are confirmed by
        # persistence (daughters seen 2 frames without merging back), not by enlargement
        res = track(m.labels, division_evidence="persistence")
        sources["tracked_labels"] = (res.tracks, res.divisions)
        if images:
            from segtopo.segment import segment_stack

            res_img = track(segment_stack(m.images, temporal=temporal),
                            division_evidence="persistence")
            sources["tracked_images"] = (res_img.tracks, res_img.divisions)
        for name, (tr, dv) in sources.items():
            f = fit(tr, dv, lookback)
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
    name = "sigma_coverage" + ("_rounding_flicker" if real else "") + (
        "" if temporal else "_frame_by_frame") + (
        f"_lookback{lookback}" if lookback != 1 else "") + (
        f"_seeds{seeds[0]}-{seeds[-1]}" if list(seeds) != list(range(10)) else "")
    out = Path(__file__).resolve().parent / "results" / f"{name}.csv"
    write_csv(out, table)
    print(f"wrote {out}")


def few(seeds=range(10), keep=(0.02, 0.04, 0.06, 0.1, 0.15, 0.2, 0.3, 0.5), draws=100):
    rng = np.random.default_rng(0)
    rows = []
    for seed in seeds:
        m = synthetic.proliferating_timelapse((300, 360), n_frames=12, seed=seed, render=False)
        sig = stats.sigma_table(m.tracks, m.divisions)
        for p in keep:
            for _ in range(draws):
                d = rng.binomial(sig["divisions"].to_numpy(), p)
                f = stats.fit_sigma(sig.assign(divisions=d), min_divisions=1, min_classes=2)
                rows.append({"seed": seed, "keep": p, "divisions": int(d.sum()),
                             "classes": int((d > 0).sum()), "success": f["success"],
                             "lambda_true": m.law["lambda"], "lambda": f["lambda"],
                             "lambda_se": f["lambda_se"]})
    t = pd.DataFrame(rows)
    t = t[t["success"]]
    t["error"] = (t["lambda"] - t["lambda_true"]).abs()
    t["covered"] = t["error"] <= 2 * t["lambda_se"]
    t["bin"] = pd.cut(t["divisions"], [0, 4, 8, 10, 14, 20, 30, 1000])
    tables = []
    for three, g in t.groupby(t["classes"] >= 3):
        print("divisions in >= 3 classes" if three else "divisions in 1-2 classes")
        s = g.groupby("bin", observed=True).agg(
            fits=("covered", "size"), coverage_2se=("covered", "mean"),
            median_se=("lambda_se", "median"), median_error=("error", "median"),
            q90_error=("error", lambda x: x.quantile(0.9))).round(3)
        print(s.to_string())
        tables.append(s.reset_index().assign(three_classes=bool(three),
                                             bin=lambda x: x["bin"].astype(str)))
    out = Path(__file__).resolve().parent / "results" / "sigma_few.csv"
    write_csv(out, pd.concat(tables, ignore_index=True))
    print(f"wrote {out}")


if __name__ == "__main__":
    if "--few" in sys.argv:
        few()
    else:
        look = sys.argv[sys.argv.index("--lookback") + 1] if "--lookback" in sys.argv else "1"
        look = look if look == "auto" else int(look)
        i = sys.argv.index("--seeds") if "--seeds" in sys.argv else None
        seeds = range(int(sys.argv[i + 1]), int(sys.argv[i + 2])) if i else range(10)
        main(images="--no-images" not in sys.argv, real="--rounding-flicker" in sys.argv,
             temporal="--no-temporal" not in sys.argv, lookback=look, seeds=seeds)
