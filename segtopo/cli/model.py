"""``segtopo model`` (solve / evolve a master-equation model) and ``segtopo fit``.

``segtopo model NAME --steady-state [--classes NMIN NMAX] [--param KEY=VALUE ...] --json``
prints one JSON object (``classes``, ``p``, ``success``, ``residual``, ...);
``--evolve T --initial p1,p2,...`` gives the distribution at time ``T`` instead.
``segtopo fit CEDH.csv [--model proliferation] [--sigma-fit sigma_fit.json] -o OUTDIR``
fits the model to a CEDH table and compares it with the reference models.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from segtopo._validate import InputError

_HELP_PARAMS = (
    "model parameter KEY=VALUE (repeatable): lambda=L or sigma=s1,s2,... (proliferation); "
    "a_plus=..., a_minus=..., law=edge|power, gamma=G (t1); t1_ratio=R (proliferation_t1); "
    "boundary=..., rate=R"
)


def register(subparsers):
    """Add the ``model`` and ``fit`` subcommands."""
    p = subparsers.add_parser(
        "model", help="solve or evolve a master-equation model of the CEDH",
        description="Steady state or time evolution of a CEDH master-equation model "
        "(proliferation, gibson, t1, proliferation_t1).")
    p.add_argument("name", metavar="NAME",
                   help="model: proliferation, gibson, t1, proliferation_t1")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--steady-state", action="store_true",
                      help="solve for the steady state (default)")
    mode.add_argument("--evolve", type=float, metavar="T", help="evolve to time T from --initial")
    p.add_argument("--initial", metavar="P1,P2,...",
                   help="initial distribution, one value per class")
    p.add_argument("--normalise", action="store_true", help="rescale --initial to sum 1")
    p.add_argument("--times", type=int, default=0, metavar="N",
                   help="with --evolve: also report N log-spaced intermediate times")
    _common(p)
    p.add_argument("--method", default="auto", help="solver method (default auto)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("-o", "--output", metavar="OUTDIR",
                   help="write model.csv, model.json, model.png")
    p.set_defaults(func=run_model)

    f = subparsers.add_parser(
        "fit", help="fit a model to a CEDH table and compare",
        description="Fit lambda (or the T1 law exponent) to a CEDH table (cedh.csv from "
        "segtopo run) by maximum likelihood and compare with the reference models.")
    f.add_argument("cedh", metavar="CEDH.csv", help="CEDH table: n_neighbors, count[, frame]")
    f.add_argument("--model", default="proliferation",
                   help="model to fit (default proliferation)")
    _common(f)
    f.add_argument("--sigma-fit", metavar="JSON",
                   help="sigma_fit.json (segtopo.stats.fit_sigma) to compare lambda with")
    f.add_argument("--json", action="store_true", help="print one JSON object")
    f.add_argument("-o", "--output", metavar="OUTDIR",
                   help="write fit.json, comparison.csv, distribution_fits.csv, fit.png")
    f.set_defaults(func=run_fit)


def _common(p):
    p.add_argument("--classes", nargs=2, type=int, metavar=("NMIN", "NMAX"),
                   help="polygon classes (default 4 9)")
    p.add_argument("--param", action="extend", nargs="+", default=[], metavar="KEY=VALUE",
                   help=_HELP_PARAMS)


def parse_params(items) -> dict:
    """Parse ``KEY=VALUE`` strings: numbers, comma lists of numbers, or words."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key or not value.strip():
            raise InputError(f"--param {item!r} must look like KEY=VALUE (e.g. lambda=1.2)")
        parts = [v.strip() for v in value.split(",")]
        try:
            nums = [float(v) for v in parts]
        except ValueError:
            if len(parts) > 1:
                raise InputError(f"--param {key}: {value!r} is not a list of numbers") from None
            out[key] = value.strip()
            continue
        out[key] = nums if len(parts) > 1 else nums[0]
    return out


def _floats(text, *, name):
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"{name} must be comma-separated numbers, got {text!r}") from None


def _jsonable(value):
    import numpy as np

    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


_SUMMARY_KEYS = ("success", "status", "message", "residual", "elapsed", "sum_p", "min_p",
                 "mean_n", "mean_rate", "mean_drift", "boundary_flux", "relaxation_time",
                 "stiffness", "method", "nfev", "njev")


def run_model(args) -> int:
    """Handle ``segtopo model``."""
    import numpy as np

    from segtopo import models

    params = parse_params(args.param)
    classes = tuple(args.classes) if args.classes else (4, 9)
    model = models.make_model(args.name, classes=classes, **params)
    if args.evolve is not None:
        if args.initial is None:
            raise InputError("--evolve needs --initial p1,p2,... (one value per class)")
        if not args.evolve >= 0 or not math.isfinite(args.evolve):
            raise InputError(f"--evolve T must be a finite time >= 0, got {args.evolve}")
        p0 = _floats(args.initial, name="--initial")
        if len(p0) != model.n_classes:
            raise InputError(f"--initial has {len(p0)} values but the model has "
                             f"{model.n_classes} classes {classes[0]}..{classes[1]}")
        times = [0.0, args.evolve]
        if args.times > 0 and args.evolve > 0:
            times = np.unique(np.concatenate(
                [[0.0], np.geomspace(min(1e-3, args.evolve), args.evolve, args.times),
                 [args.evolve]]))
        try:
            result = models.evolve(model, p0, times, method=args.method, normalise=args.normalise)
        except InputError as exc:
            raise InputError(f"--initial: {exc}") from None
    else:
        if args.initial is not None:
            raise InputError("--initial applies to --evolve only")
        result = models.steady_state(model, method=args.method)

    summary = {"model": model.name, "classes": model.classes.tolist(),
               "params": model.describe(), "p": np.asarray(result.p).tolist()}
    summary.update({k: result[k] for k in _SUMMARY_KEYS})
    if args.evolve is not None:
        summary["t"] = float(args.evolve)
        summary["initial"] = _floats(args.initial, name="--initial")
        if args.times > 0 and result.y is not None:
            summary["times"] = np.asarray(result.t).tolist()
            summary["trajectory"] = np.asarray(result.y).tolist()
    summary = _jsonable(summary)
    if args.json:
        print(json.dumps(summary))
    else:
        _print_result(summary)
    if args.output:
        from segtopo._atomic import save_figure, write_csv, write_json
        from segtopo.figures.models import plot_model_result

        out = Path(args.output)
        write_csv(out / "model.csv", models.model_table(result))
        write_json(out / "model.json", summary)
        save_figure(out / "model.png", plot_model_result(result))
        if not args.json:
            print(f"wrote {out / 'model.csv'}, {out / 'model.json'}, {out / 'model.png'}")
    return 0 if result.success else 1


def _fmt(v):
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _print_result(s):
    when = f"at t = {s['t']:g}" if "t" in s else "steady state"
    print(f"{s['model']} ({when}); {s['message']}")
    print(f"{'n':>4}  {'fraction':>12}")
    for n, p in zip(s["classes"], s["p"], strict=True):
        print(f"{n:>4}  {_fmt(p):>12}")
    for k in ("success", "residual", "sum_p", "min_p", "mean_n", "mean_rate",
              "boundary_flux", "relaxation_time", "elapsed"):
        print(f"{k}: {_fmt(s[k])}")


def run_fit(args) -> int:
    """Handle ``segtopo fit``."""
    import numpy as np

    from segtopo import compare, models
    from segtopo._validate import check_not_input

    check_not_input([args.output], [args.cedh, args.sigma_fit])
    params = parse_params(args.param)
    classes = tuple(args.classes) if args.classes else None
    from segtopo._validate import check_choice

    check_choice(args.model, models.MODELS, name="model")
    cl, counts = compare.observed_counts(args.cedh, classes=classes)
    cls = (int(cl[0]), int(cl[-1]))
    if cls[1] - cls[0] < 2:
        raise InputError(f"{args.cedh}: CEDH covers classes {cls[0]}..{cls[1]}; a model needs "
                         "at least three classes (widen --classes)")
    try:
        fitted = compare.fit_model(counts, args.model, classes=cls, params=params)
    except InputError as exc:
        raise InputError(f"--param / --model: {exc}") from None
    label = args.model + (f" ({fitted['parameter']} = {fitted['value']:.3g})"
                          if fitted["value"] is not None else "")
    predictions = {label: np.asarray(fitted["p"])}
    references = {"linear proliferation": ("proliferation", {}), "gibson": ("gibson", {}),
                  "uniform T1": ("t1", {}), "edge T1 (a- ~ n)": ("t1", {"law": "edge"})}
    dist = {label: {k: fitted[k] for k in ("l1", "kl", "chi2", "dof", "chi2_pvalue", "g",
                                         "g_pvalue", "loglik")}}
    for name, (mname, kw) in references.items():
        r = models.steady_state(models.make_model(mname, classes=cls, **kw))
        predictions[name] = r.p
        dist[name] = compare.distances(counts, r.p)
    if args.model != "t1":  # panel b of the figure: the T1 model with a fitted law
        t1_fit = compare.fit_model(counts, "t1", classes=cls)
        t1_label = f"T1 power law (gamma = {t1_fit['value']:.3g})"
        predictions[t1_label] = np.asarray(t1_fit["p"])
        dist[t1_label] = {k: t1_fit[k] for k in dist[label]}
    table = compare.compare(counts, predictions, classes=cls)
    dfits = compare.distribution_fits(counts, classes=cls)
    report = {"cedh": str(args.cedh), "classes": cl.tolist(), "counts": counts.tolist(),
              "fit": fitted, "distances": dist,
              "distribution_fits": dfits.to_dict(orient="records")}
    if args.sigma_fit:
        try:
            sigma_fit = json.loads(Path(args.sigma_fit).read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise InputError(
                f"{args.sigma_fit}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
        if not isinstance(sigma_fit, dict):
            raise InputError(f"{args.sigma_fit}: expected a JSON object with lambda, lambda_se")
        if fitted["parameter"] != "lambda":
            raise InputError(f"--sigma-fit compares lambda; model {args.model!r} fits "
                             f"{fitted['parameter']!r} (use --model proliferation)")
        try:
            report["lambda_comparison"] = compare.compare_lambda(fitted, sigma_fit)
        except InputError as exc:
            raise InputError(f"{args.sigma_fit}: {exc}") from None
    report = _jsonable(report)
    if args.json:
        print(json.dumps(report))
    else:
        _print_fit(report, table)
    if args.output:
        from segtopo._atomic import save_figure, write_csv, write_json
        from segtopo.figures.models import plot_cedh_panels

        out = Path(args.output)
        write_json(out / "fit.json", report)
        write_csv(out / "comparison.csv", table)
        write_csv(out / "distribution_fits.csv", dfits)
        t1_cols = [c for c in predictions if "T1" in c or c.startswith("t1")]
        panels = {"a) proliferation models": [c for c in predictions if c not in t1_cols],
                  "b) T1 models": t1_cols}
        fig = plot_cedh_panels(table, panels, title=f"{Path(args.cedh).name}: CEDH and models")
        save_figure(out / "fit.png", fig)
        if not args.json:
            print(f"wrote {out}/fit.json, comparison.csv, distribution_fits.csv, fit.png")
    return 0


def _print_fit(r, table):
    f = r["fit"]
    n = int(round(sum(r["counts"])))
    print(f"CEDH {r['cedh']}: {n} cells, classes {r['classes'][0]}..{r['classes'][-1]}")
    if f["value"] is not None:
        print(f"fit {f['model']}: {f['parameter']} = {_fmt(f['value'])} "
              f"({int(100 * f['level'])} % profile CI {_fmt(f['ci_low'])} .. {_fmt(f['ci_high'])})"
              + ("  [at the search bound]" if f["at_bound"] else ""))
    print(f"{'model':<34} {'L1':>7} {'KL':>8} {'G':>9} {'p(G)':>9}")
    for name, d in r["distances"].items():
        print(f"{name:<34} {_fmt(d['l1']):>7} {_fmt(d['kl']):>8} {_fmt(d['g']):>9} "
              f"{_fmt(d['g_pvalue']):>9}")
    cols = [c for c in table.columns if not c.endswith("_residual")]
    print(table[cols].to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    for row in r["distribution_fits"]:
        print(f"{row['distribution']:<10} AIC {row['aic']:.2f} (delta {row['delta_aic']:.2f})")
    if "lambda_comparison" in r:
        c = r["lambda_comparison"]
        print(f"lambda from CEDH {_fmt(c['lambda_cedh'])} vs from divisions "
              f"{_fmt(c['lambda_divisions'])} +- {_fmt(c['lambda_divisions_se'])}: "
              f"z = {_fmt(c['z'])}, p = {_fmt(c['p_value'])} "
              f"({'consistent' if c['consistent'] else 'inconsistent'})")
