"""Batch-level stages in the main process.

Pooled tables, models, simulations and the summary figures.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._atomic import save_figure, write_csv, write_json
from segtopo.pipeline.cache import _CACHE, _SUMMARY, _drop_record, _valid_record, _write_record
from segtopo.pipeline.plan import Plan
from segtopo.pipeline.scene import _jsonable
from segtopo.pipeline.stage_figures import _for_plot
from segtopo.pipeline.stage_tables import _read_cells
from segtopo.pipeline.stages import stage_available


def _stack_folder(outdir: Path, plan: Plan, name: str) -> Path:
    return outdir if plan.flat else outdir / name


def _pool(outdir: Path, plan: Plan, ok: list[str], params: dict) -> list[str]:
    from segtopo import stats

    summary = outdir / _SUMMARY
    written = []
    cedh_kw = params.get("cedh", {})
    tables = []
    for i, name in enumerate(ok):
        cells = _read_cells(_stack_folder(outdir, plan, name))
        tables.append(cells.assign(**{C.FRAME: i, "_stack": name}))
    if tables:
        cells = pd.concat(tables, ignore_index=True)
        table = stats.cedh(cells, **cedh_kw)
        interior = cells[~cells[C.IS_BORDER].astype(bool)] if cedh_kw.get(
            "interior_only", True) else cells
        per_stack = interior.groupby(C.FRAME).size()
        by_stack = table[table[C.FRAME] >= 0].copy()
        by_stack.insert(0, "stack", [ok[i] for i in by_stack[C.FRAME]])
        by_stack["cells"] = [int(per_stack.get(i, 0)) for i in by_stack[C.FRAME]]
        by_stack = by_stack.drop(columns=[C.FRAME])
        pooled = table[table[C.FRAME] == -1].drop(columns=[C.FRAME]).reset_index(drop=True)
        pooled["cells"] = len(interior)
        pooled["stacks"] = len(ok)
        write_csv(summary / "cedh.csv", pooled)
        write_csv(summary / "cedh_by_stack.csv", by_stack)
        written += ["cedh.csv", "cedh_by_stack.csv"]
    sig = [n for n in ok if (_stack_folder(outdir, plan, n) / "sigma.csv").is_file()
           and "sigma" in plan.stages.get(n, [])]
    if sig:
        t = pd.concat([pd.read_csv(_stack_folder(outdir, plan, n) / "sigma.csv") for n in sig])
        g = t.groupby(C.N_NEIGHBORS, as_index=False)[[C.CELLS, C.DIVISIONS]].sum()
        conf = params.get("sigma", {}).get("confidence", 0.95)
        with np.errstate(invalid="ignore", divide="ignore"):
            g[C.FRACTION] = np.where(g[C.CELLS] > 0, g[C.DIVISIONS] / g[C.CELLS], np.nan)
        g[C.CI_LOW], g[C.CI_HIGH] = stats.wilson_interval(g[C.DIVISIONS], g[C.CELLS],
                                                          confidence=conf)
        intervals = {plan_stack.frame_interval for plan_stack in plan.stacks
                     if plan_stack.name in sig}
        if len(intervals) == 1 and None not in intervals:
            per_hour = 3600.0 / float(next(iter(intervals)))
            g["rate_per_hour"] = g[C.FRACTION] * per_hour
            g["rate_ci_low"] = g[C.CI_LOW] * per_hour
            g["rate_ci_high"] = g[C.CI_HIGH] * per_hour
        g["stacks"] = len(sig)
        write_csv(summary / "sigma.csv", g)
        write_json(summary / "sigma_fit.json",
                   _jsonable({**stats.fit_sigma(g, confidence=conf), "stacks": len(sig)}))
        written += ["sigma.csv", "sigma_fit.json"]
    an = [n for n in ok if (_stack_folder(outdir, plan, n) / "a_n.csv").is_file()
          and "a_n" in plan.stages.get(n, [])]
    if an:
        t = pd.concat([pd.read_csv(_stack_folder(outdir, plan, n) / "a_n.csv") for n in an])
        g = t.groupby(C.N_NEIGHBORS, as_index=False)[[C.CELLS, C.GAINS, C.LOSSES]].sum()
        conf = params.get("a_n", {}).get("confidence", 0.95)
        with np.errstate(invalid="ignore", divide="ignore"):
            g[C.A_PLUS] = np.where(g[C.CELLS] > 0, g[C.GAINS] / g[C.CELLS], np.nan)
            g[C.A_MINUS] = np.where(g[C.CELLS] > 0, g[C.LOSSES] / g[C.CELLS], np.nan)
        g["a_plus_ci_low"], g["a_plus_ci_high"] = stats.poisson_interval(
            g[C.GAINS], g[C.CELLS], confidence=conf)
        g["a_minus_ci_low"], g["a_minus_ci_high"] = stats.poisson_interval(
            g[C.LOSSES], g[C.CELLS], confidence=conf)
        g["stacks"] = len(an)
        write_csv(summary / "a_n.csv", g)
        written.append("a_n.csv")
    return written


def _model_classes(spec: dict, observed: pd.DataFrame | None) -> tuple[int, int]:
    if spec.get("classes") is not None:
        return tuple(int(c) for c in spec["classes"])
    lo, hi = 4, 9
    if observed is not None:
        present = observed.loc[observed[C.COUNT] > 0, C.N_NEIGHBORS]
        if len(present):
            lo, hi = min(lo, int(present.min())), max(hi, int(present.max()))
    return max(lo, 3), hi


def _run_models(outdir: Path, plan: Plan) -> list[str]:
    """Steady states of the scene's models, compared with (and fitted to) the pooled CEDH."""
    from segtopo import compare as CMP
    from segtopo import models as M

    spec = plan.scene.models
    summary = outdir / _SUMMARY
    (summary / "lambda_test.json").unlink(missing_ok=True)
    observed = pd.read_csv(summary / "cedh.csv") if (summary / "cedh.csv").is_file() else None
    lo, hi = _model_classes(spec, observed)
    obs = None
    if observed is not None:
        obs = observed[(observed[C.N_NEIGHBORS] >= lo) & (observed[C.N_NEIGHBORS] <= hi)]
        if int(obs[C.COUNT].sum()) == 0:
            obs = None
    rows, states, curves, fits = [], [], {}, {}
    for name in spec["names"]:
        fixed = dict(spec["params"].get(name, {}))
        res = M.solve(name, classes=(lo, hi), **fixed)
        p = np.asarray(res.p, float)
        label = name
        curves[label] = p
        row = {"model": label, "fitted": False, "parameter": None, "value": None,
               "ci_low": None, "ci_high": None, "success": bool(getattr(res, "success", True)),
               "params": json.dumps(_jsonable(fixed), sort_keys=True)}
        if obs is not None:
            cl, counts = CMP.observed_counts(obs, classes=(lo, hi))
            row.update(CMP.distances(counts, p, n_params=0))
        rows.append(row)
        if spec.get("fit") and obs is not None and CMP.FIT_PARAMETERS.get(name):
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore", RuntimeWarning)  # scipy's bounded Brent
                fit = CMP.fit_model(obs, name, classes=(lo, hi), params=fixed)
            label = f"{name} (fitted {fit['parameter']})"
            curves[label] = np.asarray(fit["p"], float)
            frow = {"model": label, "fitted": True, "parameter": fit["parameter"],
                    "value": fit["value"], "ci_low": fit["ci_low"], "ci_high": fit["ci_high"],
                    "success": True, "params": json.dumps(_jsonable(fixed), sort_keys=True)}
            frow.update({k: fit[k] for k in ("n", "l1", "kl", "chi2", "dof", "chi2_pvalue", "g",
                                            "g_pvalue", "loglik", "loglik_saturated")
                         if k in fit})
            rows.append(frow)
            fits[name] = fit
    if spec.get("fit") and obs is not None:
        _lambda_test(summary, obs, (lo, hi), spec, fits.get("proliferation"))
    classes = np.arange(lo, hi + 1)
    for label, p in curves.items():
        states.append(pd.DataFrame({"model": label, C.N_NEIGHBORS: classes, C.FRACTION: p}))
    table = pd.DataFrame(rows)
    if obs is not None:
        table["cells"] = int(observed["cells"].iloc[0]) if "cells" in observed.columns else \
            int(observed[C.COUNT].sum())
        table["cells_in_classes"] = int(obs[C.COUNT].sum())
    write_csv(summary / "model_states.csv", pd.concat(states, ignore_index=True))
    write_csv(summary / "models.csv", table)
    out = ["model_states.csv", "models.csv"]
    if obs is not None:
        comp = CMP.compare(obs, dict(curves), classes=(lo, hi))
        comp["cells"] = int(obs[C.COUNT].sum())
        write_csv(summary / "comparison.csv", comp)
        out.append("comparison.csv")
    if (summary / "lambda_test.json").is_file():
        out.append("lambda_test.json")
    return out


def _lambda_test(summary: Path, obs, classes, spec: dict, fit) -> None:
    """Lambda from the CEDH vs from divisions, always with sigma-weighted proliferation.

    The CEDH fit is the scene's ``proliferation`` fit when it lists that model, else one
    made here with the scene's parameters for it (whatever other models the scene lists:
    the test is of sigma_n = exp(lambda n) weighting which cells divide).
    """
    from segtopo import compare as CMP

    if not (summary / "sigma_fit.json").is_file():
        return
    with open(summary / "sigma_fit.json") as fh:
        sfit = json.load(fh)
    if not sfit.get("success") or sfit.get("lambda") is None:
        return
    if fit is None:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)  # scipy's bounded Brent
            fit = CMP.fit_model(obs, "proliferation", classes=classes,
                                params=dict(spec["params"].get("proliferation", {})))
    test = CMP.compare_lambda(fit, sfit)
    write_json(summary / "lambda_test.json", _jsonable(
        {**test, "model": "proliferation",
         "model_description": "sigma-weighted proliferation: dividing cells chosen with "
                              "weight sigma_n = exp(lambda n)"}))


def _run_simulation(folder: Path, spec: dict, dpi: int) -> list[str]:
    """Run one vertex simulation into ``folder`` (the files of ``segtopo simulate``)."""
    from segtopo.figures import vertex as FV
    from segtopo.vertex import experiments as VX
    from segtopo.vertex import tables as VT

    res = VX.run_experiment(spec["experiment"], params=dict(spec["params"]) or None,
                            **spec["options"])
    tables = VT.write_outputs(res, folder, pixel_size=spec["pixel_size"], frames=spec["frames"])
    save_figure(folder / "summary.png", FV.plot_simulation(
        tables, title=f"vertex model: {spec['name']}"), dpi=dpi)
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")
                  if p.is_file() and _CACHE not in p.parts)


def _simulation_summary(outdir: Path, specs: list[dict]) -> list[str]:
    from segtopo.vertex import tables as VT

    rows = []
    for spec in specs:
        folder = outdir / "simulations" / spec["name"]
        with open(folder / "config.json") as fh:
            cfg = json.load(fh)
        with open(folder / "sigma_fit.json") as fh:
            fit = json.load(fh)
        cedh = pd.read_csv(folder / "cedh.csv")
        last = VT.cedh_last(cedh)
        final = cedh[cedh[C.FRAME] == cedh[C.FRAME].max()]
        rows.append({
            "simulation": spec["name"], "experiment": spec["experiment"],
            "success": cfg.get("success"), "message": cfg.get("message"),
            "cells": int(final["n_cells"].iloc[0]) if "n_cells" in final.columns else None,
            "interior_cells": int(final[C.COUNT].sum()),
            "divisions": len(pd.read_csv(folder / "divisions.csv")),
            "t1_events": len(pd.read_csv(folder / "t1_events.csv")),
            **{f"p{int(n)}": float(f) for n, f in last.items()},
            "l1_to_published": float(VT.l1_distance(last, VT.PUBLISHED_CEDH)),
            "lambda": fit.get("lambda"), "lambda_se": fit.get("lambda_se"),
        })
    write_csv(outdir / _SUMMARY / "simulation.csv", pd.DataFrame(rows))
    return ["simulation.csv"]


def _tracking_charts(folder: Path) -> list[str]:
    """Draw sigma.png and a_n.png from the tables in ``folder``; return the files written."""
    from segtopo.figures import raster as FR

    out = []
    if (folder / "sigma.csv").is_file():
        with open(folder / "sigma_fit.json") as fh:
            fit = json.load(fh)
        FR.save_sigma_chart(folder / "sigma.png", pd.read_csv(folder / "sigma.csv"), fit)
        out.append("sigma.png")
    if (folder / "a_n.csv").is_file():
        FR.save_a_n_chart(folder / "a_n.png", pd.read_csv(folder / "a_n.csv"))
        out.append("a_n.png")
    return out


def stack_charts(outdir: Path, plan: Plan) -> list[str]:
    """Draw every stack's charts (cedh.png and, for time-lapses, sigma.png, a_n.png).

    Pillow charts (:mod:`segtopo.figures.raster`), drawn here after the stacks with the
    pooled ones; stacks whose figure stage did not run (failed, or figures skipped) get
    none. Returns the files written, relative to ``outdir``.
    """
    from segtopo.figures import raster as FR

    out = []
    for st in plan.stacks:
        folder = _stack_folder(outdir, plan, st.name)
        if "figures" not in plan.stages.get(st.name, []) or not (
                folder / "overlay.png").is_file() or not (folder / "cedh.csv").is_file():
            continue
        FR.save_cedh_chart(folder / "cedh.png", _for_plot(pd.read_csv(folder / "cedh.csv")),
                           label=st.name)
        prefix = "" if plan.flat else f"{st.name}/"
        out += [f"{prefix}{f}" for f in ["cedh.png", *_tracking_charts(folder)]]
    return out


def _summary_figures(outdir: Path, plan: Plan, dpi: int) -> list[str]:
    """The batch's figures: pooled CEDH (with the models), sigma_n, a_n, every stack's charts.

    ``dpi`` sizes the matplotlib model figure drawn when there is no pooled CEDH; the
    charts are Pillow PNGs of a fixed size.
    """
    summary = outdir / _SUMMARY
    out = []
    if stage_available("figures"):
        return out
    from segtopo.figures import raster as FR

    charts = [f"../{f}" for f in stack_charts(outdir, plan)]
    if (summary / "cedh.csv").is_file():
        cedh = pd.read_csv(summary / "cedh.csv")
        models = None
        if (summary / "model_states.csv").is_file():
            st = pd.read_csv(summary / "model_states.csv")
            models = {m: g for m, g in st.groupby("model", sort=False)}
        FR.save_cedh_chart(summary / "cedh.png", _for_plot(cedh.assign(**{C.FRAME: -1})),
                           label=f"{plan.scene.name} pooled", models=models)
        out.append("cedh.png")
    if not (summary / "cedh.csv").is_file() and (summary / "model_states.csv").is_file():
        from segtopo.figures import models as FM

        st = pd.read_csv(summary / "model_states.csv")
        wide = st.pivot(index=C.N_NEIGHBORS, columns="model", values=C.FRACTION)
        wide = wide[list(dict.fromkeys(st["model"]))].reset_index()
        wide.columns.name = None
        save_figure(summary / "models.png", FM.plot_cedh_models(
            wide, title=f"{plan.scene.name}: model steady states"), dpi=dpi)
        out.append("models.png")
    return out + _tracking_charts(summary) + charts


def _run_batch_stage(outdir: Path, stage: str, key: str, func, folder: Path | None = None
                     ) -> dict:
    folder = outdir / _SUMMARY if folder is None else folder
    rec = _valid_record(folder, stage, key)
    if rec is not None:
        return {"cached": True, "seconds": 0.0, "computed_seconds": rec.get("seconds"),
                "key": key}
    _drop_record(folder, stage)
    t0 = time.perf_counter()
    outputs = func()
    dt = time.perf_counter() - t0
    _write_record(folder, stage, key, outputs, dt)
    return {"cached": False, "seconds": round(dt, 4), "computed_seconds": round(dt, 4),
            "key": key}
