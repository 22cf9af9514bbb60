"""The report of a batch: one self-contained HTML page, and a plain-text terminal summary.

:func:`write_report` assembles what :func:`segtopo.pipeline.run_batch` wrote (pooled
tables and figures in ``OUTDIR/summary/``, the per-stack figures, the manifest) into
``OUTDIR/report.html``: figures are embedded (base64 PNG, and the animated GIF of a
time-lapse), so the file can be mailed or opened anywhere without the folder beside it.
Sections: the pooled CEDH with confidence intervals against the published reference and
the model steady states, sigma_n with its exponential fit, a_n^+ / a_n^-, the model
comparison (a value with its interval in one cell; infinite statistics explained), one
block per stack (overlay, time-lapse animation with the divisions and T1 changes marked,
CEDH and time-lapse figures, or its error), and the run's timings: seconds spent in this
run, the cost of cached stages when they were computed, and the share of the figures.
:func:`terminal_summary` gives the same headline numbers as text.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._atomic import write_text

__all__ = ["write_report", "render_report", "terminal_summary"]

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;
max-width:1100px;color:#222;line-height:1.4;padding:0 1em}
h1{font-size:1.6em;margin-bottom:.2em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;
margin-top:1.6em} h3{margin-bottom:.3em}
table{border-collapse:collapse;margin:.5em 0;font-size:.9em}
.tw{max-width:100%;overflow-x:auto} .note{font-size:.9em;color:#444;max-width:60em}
figure{margin:0} figcaption{font-size:.85em;color:#555;max-width:640px}
td,th{border:1px solid #ccc;padding:.2em .5em;text-align:right}
th{background:#f2f2f2;white-space:nowrap}
td.l,th.l{text-align:left} .fail{color:#b00020;font-weight:600} .ok{color:#1b7e1b}
.figs{display:flex;flex-wrap:wrap;gap:1em;align-items:flex-start}
.figs img{max-width:100%;height:auto;border:1px solid #ddd} .muted{color:#777;font-size:.9em}
.stack{border:1px solid #ddd;border-radius:6px;padding:.5em 1em;margin:1em 0}
code{background:#f5f5f5;padding:0 .2em}
"""


_MIME = {".png": "image/png", ".gif": "image/gif"}


def _img(path: Path, alt: str, width: int | None = None) -> str:
    if not path.is_file():
        return ""
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    w = f' style="max-width:{width}px"' if width else ""
    mime = _MIME.get(path.suffix.lower(), "image/png")
    return f'<img alt="{html.escape(alt)}" src="data:{mime};base64,{data}"{w}>'


def _fmt(v, digits: int = 3) -> str:
    """A table cell: 3 significant digits, "∞" for infinities, "0" for -0, "–" for NaN."""
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return "–"
        if math.isinf(v):
            return "∞" if v > 0 else "−∞"
        if v == 0:
            return "0"
        return f"{v:.{digits}g}"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return html.escape(str(v))


def _ci(v, lo, hi) -> str:
    """``value [low, high]`` in one cell."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{_fmt(v)} <span class=\"muted\">[{_fmt(lo)}, {_fmt(hi)}]</span>"


def _is_text(s: pd.Series) -> bool:
    return s.dtype == object or pd.api.types.is_string_dtype(s)


def _table(df: pd.DataFrame, *, max_rows: int = 60, html_cols: tuple = ()) -> str:
    """An HTML table that scrolls sideways rather than overflowing the page.

    Columns in ``html_cols`` hold ready-made HTML (values with their intervals).
    """
    if df is None or not len(df):
        return '<p class="muted">(empty)</p>'
    left = {c: _is_text(df[c]) and c not in html_cols for c in df.columns}
    head = "".join(f'<th class="{"l" if left[c] else ""}">{html.escape(str(c))}</th>'
                   for c in df.columns)
    rows = []
    for _, r in df.head(max_rows).iterrows():
        cells = "".join(
            f'<td class="{"l" if left[c] else ""}">'
            f"{r[c] if c in html_cols else _fmt(r[c])}</td>" for c in df.columns)
        rows.append(f"<tr>{cells}</tr>")
    more = (f'<p class="muted">... {len(df) - max_rows} more rows in the CSV</p>'
            if len(df) > max_rows else "")
    return f'<div class="tw"><table><tr>{head}</tr>{"".join(rows)}</table></div>{more}'


def _class_table(t: pd.DataFrame, *, rate: bool = False) -> pd.DataFrame:
    """CEDH / sigma_n rows as one value-with-interval column per quantity."""
    out = pd.DataFrame({"n": t[C.N_NEIGHBORS].astype(int)})
    for col in (C.CELLS, C.COUNT, C.DIVISIONS):
        if col in t.columns and not (col == C.CELLS and C.COUNT in t.columns):
            out[col] = t[col].astype(int)
    out["fraction [95 % CI]"] = [_ci(v, lo, hi) for v, lo, hi in
                                 zip(t[C.FRACTION], t[C.CI_LOW], t[C.CI_HIGH], strict=True)]
    if rate and "rate_per_hour" in t.columns:
        out["per hour [95 % CI]"] = [_ci(v, lo, hi) for v, lo, hi in zip(
            t["rate_per_hour"], t["rate_ci_low"], t["rate_ci_high"], strict=True)]
    return out


def _a_n_table(t: pd.DataFrame) -> pd.DataFrame:
    out = pd.DataFrame({"n": t[C.N_NEIGHBORS].astype(int), "cells": t[C.CELLS].astype(int),
                        "gains": t[C.GAINS].astype(int), "losses": t[C.LOSSES].astype(int)})
    for col, name in ((C.A_PLUS, "a_n+ [95 % CI]"), (C.A_MINUS, "a_n− [95 % CI]")):
        out[name] = [_ci(v, lo, hi) for v, lo, hi in zip(
            t[col], t[f"{col}_ci_low"], t[f"{col}_ci_high"], strict=True)]
    return out


def _wide_by_class(t: pd.DataFrame, index: str) -> pd.DataFrame:
    wide = t.pivot(index=index, columns=C.N_NEIGHBORS, values=C.FRACTION)
    wide = wide[sorted(wide.columns)]
    wide.columns = [f"n = {int(c)}" for c in wide.columns]
    wide.columns.name = None
    return wide


def _impossible_classes(states: pd.DataFrame | None, cedh: pd.DataFrame | None) -> dict:
    """Model -> classes it gives probability 0 although the data has cells there."""
    if states is None or cedh is None:
        return {}
    seen = set(cedh.loc[cedh[C.COUNT] > 0, C.N_NEIGHBORS].astype(int))
    zero = states[(states[C.FRACTION] <= 0) & states[C.N_NEIGHBORS].isin(seen)]
    return {m: sorted(g[C.N_NEIGHBORS].astype(int)) for m, g in zero.groupby("model")}


def _params_text(text) -> str:
    """``{"lambda": 0.0}`` -> ``lambda = 0`` (the fixed parameters of a model run)."""
    try:
        params = json.loads(text) if isinstance(text, str) else {}
    except ValueError:
        return html.escape(str(text))
    return ", ".join(f"{html.escape(str(k))} = {_fmt(v)}" for k, v in params.items()) or "–"


def _models_table(models: pd.DataFrame) -> pd.DataFrame:
    out = pd.DataFrame({"model": models["model"]})
    if "params" in models.columns and (models["params"].fillna("{}") != "{}").any():
        out["fixed parameters"] = [_params_text(t) for t in models["params"]]
    if "value" in models.columns and models["value"].notna().any():
        out["fitted parameter [95 % CI]"] = [
            f"{html.escape(str(p))} = {_ci(v, lo, hi)}" if isinstance(p, str) and p else "–"
            for p, v, lo, hi in zip(models["parameter"], models["value"], models["ci_low"],
                                    models["ci_high"], strict=True)]
    for col, name in (("l1", "L1"), ("kl", "KL"), ("chi2", "χ²"), ("dof", "dof"),
                      ("chi2_pvalue", "p (χ²)"), ("g", "G"), ("g_pvalue", "p (G)")):
        if col in models.columns:
            out[name] = models[col]
    return out


def _simulation_table(sim: pd.DataFrame) -> pd.DataFrame:
    """One row per simulation: sizes, events, final CEDH by class, distance, lambda."""
    out = sim[["simulation", "experiment"]].copy()
    for col, name in (("cells", "cells"), ("interior_cells", "interior"),
                      ("divisions", "divisions"), ("t1_events", "T1 events")):
        if col in sim.columns:
            out[name] = sim[col]
    for col in sim.columns:
        if col.startswith("p") and col[1:].isdigit():
            out[f"n = {col[1:]}"] = sim[col]
    if "l1_to_published" in sim.columns:
        out["L1 to published"] = sim["l1_to_published"]
    if "lambda" in sim.columns:
        out["lambda ± se"] = [f"{_fmt(v)} ± {_fmt(e)}" for v, e in
                              zip(sim["lambda"], sim["lambda_se"], strict=True)]
    return out


def _comparison_table(comp: pd.DataFrame) -> pd.DataFrame:
    """Per class: the observed fraction, then each model's probability (Pearson residual)."""
    out = pd.DataFrame({"n": comp[C.N_NEIGHBORS].astype(int),
                        "cells": comp[C.COUNT].astype(int),
                        "observed [95 % CI]": [_ci(v, lo, hi) for v, lo, hi in zip(
                            comp[C.FRACTION], comp[C.CI_LOW], comp[C.CI_HIGH], strict=True)]})
    for col in comp.columns:
        if f"{col}_residual" in comp.columns:
            out[html.escape(col)] = [f"{_fmt(p)} <span class=\"muted\">({_fmt(r, 2)})</span>"
                                     for p, r in zip(comp[col], comp[f"{col}_residual"],
                                                     strict=True)]
    return out


def _read_csv(path: Path):
    return pd.read_csv(path) if path.is_file() else None


def _read_json(path: Path):
    if not path.is_file():
        return None
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def _stack_folder(outdir: Path, manifest: dict, name: str) -> Path:
    flat = len(manifest.get("stacks", {})) == 1 and manifest.get("scene", {}).get("source") is None
    return outdir if flat else outdir / name


def _fit_line(fit: dict) -> str:
    if not fit:
        return ""
    if not fit.get("success"):
        return f"WARNING: lambda not estimated: {fit.get('message', '')}"
    lam, se = fit.get("lambda"), fit.get("lambda_se")
    lo, hi = fit.get("lambda_ci_low"), fit.get("lambda_ci_high")
    return (f"sigma_n = A exp(lambda n): lambda = {_fmt(lam)} +- {_fmt(se)} (95 % CI "
            f"{_fmt(lo)} .. {_fmt(hi)}), A = {_fmt(fit.get('A'))}; {fit.get('n_divisions')} "
            f"divisions in {fit.get('n_cells')} cell-frames")


def _lambda_line(test: dict) -> str:
    verdict = "consistent" if test.get("consistent") else "NOT consistent"
    model = test.get("model")
    if model == "proliferation":
        model = f" (sigma-weighted {model})"
    else:
        model = f" ({model})" if model else ""
    return (f"lambda from the CEDH{model} {_fmt(test.get('lambda_cedh'))} +- "
            f"{_fmt(test.get('lambda_cedh_se'))} vs from divisions "
            f"{_fmt(test.get('lambda_divisions'))} +- {_fmt(test.get('lambda_divisions_se'))}: "
            f"{verdict} (p = {_fmt(test.get('p_value'))})")


def _timings(manifest: dict) -> pd.DataFrame:
    rows = []
    for name, res in manifest.get("stacks", {}).items():
        for stage, info in res.get("stages", {}).items():
            rows.append({"stack": name, "stage": stage,
                         "cached": bool(info.get("cached")),
                         "seconds": float(info.get("seconds") or 0.0),
                         "computed_seconds": float(info.get("computed_seconds") or 0.0)})
    for stage, info in manifest.get("summary", {}).items():
        rows.append({"stack": "(batch)", "stage": stage, "cached": bool(info.get("cached")),
                     "seconds": float(info.get("seconds") or 0.0),
                     "computed_seconds": float(info.get("computed_seconds") or 0.0)})
    return pd.DataFrame(rows, columns=["stack", "stage", "cached", "seconds",
                                       "computed_seconds"])


def _timing_table(t: pd.DataFrame) -> pd.DataFrame:
    """Per stage: runs, cache hits, seconds this run and, for cached ones, when computed."""
    rows = []
    for stage, g in t.groupby("stage", sort=False):
        hits = int(g["cached"].sum())
        runs = int((~g["cached"]).sum())
        now = float(g.loc[~g["cached"], "seconds"].sum())
        then = float(g.loc[g["cached"], "computed_seconds"].sum())
        if runs and hits:
            shown = f"{now:.3g} s + {hits} cached ({then:.3g} s when computed)"
        elif hits:
            shown = f"cached ({then:.3g} s when computed)"
        else:
            shown = f"{now:.3g} s"
        rows.append({"stage": stage, "computed": runs, "cached": hits, "time": shown})
    return pd.DataFrame(rows)


def _figure_share(manifest: dict) -> str:
    """``figures X s of Y s (Z %)``: the figure stages' share of the run's wall time."""
    t = _timings(manifest)
    total = float(manifest.get("seconds") or 0.0)
    figs = t[(t["stage"] == "figures") & ~t["cached"]]["seconds"].sum() if len(t) else 0.0
    cached = t[(t["stage"] == "figures") & t["cached"]] if len(t) else t
    text = f"figures {figs:.2f} s of the run's {total:.2f} s"
    if total > 0:
        text += f" ({100 * figs / total:.0f} %)"
    if len(cached):
        text += (f"; {len(cached)} figure stage(s) cached "
                 f"({cached['computed_seconds'].sum():.2f} s when computed)")
    return text


def _models_section(summary: Path, models, cedh) -> list[str]:
    """The report's Models section: fit table, why a row is infinite, residuals, states."""
    parts = []
    parts.append("<h2>Models</h2>")
    test = _read_json(summary / "lambda_test.json")
    if test:
        parts.append(f"<p><b>{html.escape(_lambda_line(test))}</b></p>")
    parts.append(_img(summary / "models.png", "model steady states", 760))
    states = _read_csv(summary / "model_states.csv")
    impossible = _impossible_classes(states, cedh)
    title = "Fit to the pooled CEDH" if "l1" in models.columns else "Models run"
    cells_note = (f" ({int(models['cells_in_classes'].iloc[0])} cells in the classes "
                  "compared)" if "cells_in_classes" in models.columns else "")
    parts.append(f"<h3>{title}{cells_note}</h3>")
    parts.append('<p class="muted">L1: sum of absolute differences of the fractions; KL: '
                 "Kullback-Leibler divergence of the model from the data; χ² and G: "
                 "goodness-of-fit statistics with their p-values (small p: the model is "
                 "rejected).</p>")
    parts.append(_table(_models_table(models),
                        html_cols=("fitted parameter [95 % CI]", "fixed parameters")))
    for name, classes in impossible.items():
        cl = ", ".join(map(str, classes))
        count = int(cedh.loc[cedh[C.N_NEIGHBORS].isin(classes), C.COUNT].sum())
        parts.append(
            f'<p class="note"><b>Why {html.escape(name)} shows ∞ and p = 0.</b> Its steady '
            f"state gives {cl}-sided cells a probability of exactly 0, yet the data has "
            f"{count} of them. Under that model they are impossible, so the likelihood is "
            "0: KL, χ² and G are infinite, their p-values are 0, and the Pearson residual "
            f"of class {cl} is −∞ (its probability is shown as 0, never −0). The model is "
            "rejected by those cells alone; L1, which has no logarithm or division, stays "
            "finite and is the distance to compare it by.</p>")
    comp = _read_csv(summary / "comparison.csv")
    if comp is not None:
        parts.append("<h3>Per class: model probability (Pearson residual)</h3>"
                     '<p class="muted">Residual = (observed − expected count) / '
                     "√expected; |residual| > 2 marks a class the model misses.</p>")
        cols = _comparison_table(comp)
        parts.append(_table(cols, html_cols=tuple(cols.columns[2:])))
    if states is not None:
        parts.append("<h3>Steady states (fraction of cells)</h3>"
                     + _table(_wide_by_class(states, "model").reset_index()))
    return parts


def render_report(outdir, manifest: dict) -> str:
    """Return the HTML text of the report of the batch in ``outdir``.

    Parameters
    ----------
    outdir : str or Path
        The output folder of :func:`segtopo.pipeline.run_batch`.
    manifest : dict
        Its manifest (``manifest.json``).

    Returns
    -------
    str
    """
    outdir = Path(outdir)
    summary = outdir / "summary"
    scene = manifest.get("scene", {})
    stacks = manifest.get("stacks", {})
    failed = manifest.get("failed", [])
    parts = [f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>segtopo "
             f"report: {html.escape(scene.get('name', ''))}</title><style>{_CSS}</style>"
             "</head><body>"]
    parts.append(f"<h1>segtopo report: {html.escape(scene.get('name', ''))}</h1>")
    status = manifest.get("status", "")
    cls = "fail" if failed else "ok"
    parts.append(
        f'<p><span class="{cls}">{html.escape(status)}</span>: {len(stacks)} stack(s), '
        f"{len(failed)} failed; {_fmt(manifest.get('seconds', float('nan')))} s on "
        f"{html.escape(str(manifest.get('scheduler')))}. segtopo "
        f"{html.escape(manifest.get('segtopo_version', ''))}, Python "
        f"{html.escape(manifest.get('python', ''))}. "
        f"{html.escape(scene.get('description', '') or '')}</p>")
    if failed:
        parts.append("<h2>Failed stacks</h2><ul>")
        for n in failed:
            parts.append(f'<li><b>{html.escape(n)}</b>: <span class="fail">'
                         f"{html.escape(str(stacks.get(n, {}).get('error')))}</span></li>")
        parts.append("</ul>")

    cedh = _read_csv(summary / "cedh.csv")
    if cedh is not None:
        n_cells = int(cedh["cells"].iloc[0]) if "cells" in cedh.columns and len(cedh) else 0
        parts.append(f"<h2>Cell-edge distribution (pooled, {n_cells} interior cells)</h2>")
        parts.append('<p class="muted">Bars: this batch, coloured by class, with Wilson 95 % '
                     "intervals; diamonds: the published pooled CEDH (Gibson et al.); lines: "
                     "model steady states. Border cells are left out.</p>")
        parts.append(f'<div class="figs">{_img(summary / "cedh.png", "pooled CEDH")}'
                     f"{_table(_class_table(cedh), html_cols=('fraction [95 % CI]',))}</div>")
        by_stack = _read_csv(summary / "cedh_by_stack.csv")
        if by_stack is not None and by_stack["stack"].nunique() > 1:
            wide = _wide_by_class(by_stack, "stack")
            wide.insert(0, "cells", by_stack.groupby("stack")["cells"].first())
            parts.append("<h3>Per stack (fraction of its interior cells)</h3>"
                         + _table(wide.reset_index()))
    sigma = _read_csv(summary / "sigma.csv")
    if sigma is not None:
        fit = _read_json(summary / "sigma_fit.json") or {}
        parts.append("<h2>Division rate sigma_n</h2>")
        parts.append(f"<p>{html.escape(_fit_line(fit))}</p>")
        parts.append(f'<div class="figs">{_img(summary / "sigma.png", "sigma_n")}'
                     + _table(_class_table(sigma, rate=True),
                              html_cols=("fraction [95 % CI]", "per hour [95 % CI]"))
                     + "</div>")
    a_n = _read_csv(summary / "a_n.csv")
    if a_n is not None:
        parts.append("<h2>T1 transitions: a_n<sup>+</sup>, a_n<sup>−</sup></h2>")
        parts.append('<p class="muted">Edges gained (+) and lost (−) by T1 changes per cell '
                     "and frame interval, exact Poisson 95 % intervals.</p>")
        parts.append(f'<div class="figs">{_img(summary / "a_n.png", "a_n")}'
                     + _table(_a_n_table(a_n), html_cols=("a_n+ [95 % CI]", "a_n− [95 % CI]"))
                     + "</div>")
    models = _read_csv(summary / "models.csv")
    if models is not None:
        parts += _models_section(summary, models, cedh)
    sim = _read_csv(summary / "simulation.csv")
    if sim is not None:
        parts.append("<h2>Vertex simulations</h2>" + _table(_simulation_table(sim),
                                                           html_cols=("lambda ± se",)))
        for _, row in sim[~sim["success"].astype(bool)].iterrows():
            parts.append(f'<p class="fail">{html.escape(str(row["simulation"]))}: '
                         f"{html.escape(str(row['message']))}</p>")
        figs = "".join(_img(outdir / "simulations" / str(n) / "summary.png", f"simulation {n}",
                            1060) for n in sim["simulation"])
        if figs:
            parts.append(f'<div class="figs">{figs}</div>')

    if stacks:
        parts.append("<h2>Stacks</h2>")
    for name, res in stacks.items():
        folder = _stack_folder(outdir, manifest, name)
        st = res.get("status")
        parts.append(f'<div class="stack"><h3>{html.escape(name)} '
                     f'<span class="{"ok" if st == "ok" else "fail"}">({html.escape(str(st))})'
                     f"</span></h3>")
        parts.append(f'<p class="muted">{html.escape(str(res.get("kind")))}, '
                     f"{res.get('n_frames')} frame(s); "
                     f"{html.escape(', '.join(Path(p).name for p in res.get('inputs', {})))}</p>")
        if res.get("error"):
            parts.append(f'<p class="fail">{html.escape(res["error"])}</p>')
        blocks = []
        if (folder / "overlay.png").is_file():
            blocks.append(f"<figure>{_img(folder / 'overlay.png', f'{name} overlay', 640)}"
                          "<figcaption>Cells coloured by their number of neighbours, outlined; "
                          "border cells dimmed (left out of the statistics).</figcaption>"
                          "</figure>")
        if (folder / "timelapse.gif").is_file():
            blocks.append(f"<figure>{_img(folder / 'timelapse.gif', f'{name} time-lapse', 640)}"
                          "<figcaption>Every frame in turn: magenta rings mark divisions "
                          "(on the mother, in the first frame of its daughters); yellow / "
                          "orange lines join the two cells of a T1 change that gained / lost "
                          "their contact.</figcaption></figure>")
        blocks += [_img(folder / f, f"{name} {f}") for f in
                   ("cedh.png", "sigma.png", "a_n.png")]
        figs = "".join(blocks)
        if figs:
            parts.append(f'<div class="figs">{figs}</div>')
        fit = _read_json(folder / "sigma_fit.json")
        if fit:
            parts.append(f"<p>{html.escape(_fit_line(fit))}</p>")
        parts.append("</div>")

    t = _timings(manifest)
    if len(t):
        parts.append("<h2>Timings</h2>")
        parts.append(f"<p>{html.escape(_figure_share(manifest))}</p>")
        parts.append(_table(_timing_table(t)))
        parts.append('<p class="muted">Stage times add up over the worker processes, so with '
                     "several workers they can exceed the run's wall time. A cached stage "
                     "costs nothing in this run; its time when it was computed is shown. "
                     "The full table is in manifest.json.</p>")
    deps = manifest.get("dependencies", {})
    if deps:
        parts.append('<h2>Versions</h2><p class="muted">' + html.escape(
            ", ".join(f"{k} {v}" for k, v in deps.items())) + "</p>")
    parts.append("</body></html>\n")
    return "".join(parts)


def write_report(outdir, manifest: dict) -> Path:
    """Write ``OUTDIR/report.html`` (atomically) and return its path."""
    outdir = Path(outdir)
    return write_text(outdir / "report.html", render_report(outdir, manifest))


def terminal_summary(outdir, manifest: dict) -> str:
    """Return a plain-text summary of a batch: status, pooled CEDH, sigma fit, models, timings."""
    outdir = Path(outdir)
    summary = outdir / "summary"
    stacks = manifest.get("stacks", {})
    failed = manifest.get("failed", [])
    lines = [f"{manifest.get('status', '')}: {len(stacks) - len(failed)} of {len(stacks)} "
             f"stack(s) ok in {_fmt(manifest.get('seconds', float('nan')))} s "
             f"({manifest.get('scheduler')})"]
    hits = sum(1 for r in stacks.values() for s in r.get("stages", {}).values() if s["cached"])
    runs = sum(1 for r in stacks.values() for s in r.get("stages", {}).values()
               if not s["cached"])
    lines.append(f"stages: {runs} computed, {hits} taken from the cache; "
                 f"{_figure_share(manifest)}")
    for n in failed:
        lines.append(f"FAILED {n}: {stacks.get(n, {}).get('error')}")
    cedh = _read_csv(summary / "cedh.csv")
    if cedh is not None and len(cedh):
        cells = int(cedh["cells"].iloc[0]) if "cells" in cedh.columns else int(cedh[C.COUNT].sum())
        frac = "  ".join(f"{int(n)}:{f * 100:.1f}%" for n, f in
                         zip(cedh[C.N_NEIGHBORS], cedh[C.FRACTION], strict=False) if f == f)
        lines.append(f"pooled CEDH ({cells} interior cells): {frac}")
    fit = _read_json(summary / "sigma_fit.json")
    if fit:
        lines.append(_fit_line(fit))
    models = _read_csv(summary / "models.csv")
    if models is not None and "l1" in models.columns and models["l1"].notna().any():
        best = models.sort_values("l1").iloc[0]
        lines.append(f"models: closest to the pooled CEDH is {best['model']} "
                     f"(L1 distance {best['l1']:.3f}, G-test p = {_fmt(best.get('g_pvalue'))})")
    elif models is not None:
        lines.append(f"models: {', '.join(map(str, models['model']))} (steady states in "
                     f"{summary / 'model_states.csv'})")
    test = _read_json(summary / "lambda_test.json")
    if test:
        lines.append(_lambda_line(test))
    lines.append(f"report: {outdir / 'report.html'}")
    return "\n".join(lines)
