"""The report of a batch: one self-contained HTML page, and a plain-text terminal summary.

:func:`write_report` assembles what :func:`segtopo.pipeline.run_batch` wrote (pooled
tables and figures in ``OUTDIR/summary/``, the per-stack figures, the manifest) into
``OUTDIR/report.html``: figures are embedded as base64 PNG, so the file can be mailed or
opened anywhere without the folder beside it. Sections: the pooled CEDH with confidence
intervals against the published reference and the model steady states, sigma_n with its
exponential fit, a_n^+ / a_n^-, the model comparison table, one block per stack (overlay,
CEDH and time-lapse figures, or its error), and the run's timings and cache hits.
:func:`terminal_summary` gives the same headline numbers as text.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path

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
td,th{border:1px solid #ccc;padding:.2em .5em;text-align:right} th{background:#f2f2f2}
td.l,th.l{text-align:left} .fail{color:#b00020;font-weight:600} .ok{color:#1b7e1b}
.figs{display:flex;flex-wrap:wrap;gap:1em;align-items:flex-start}
.figs img{max-width:100%;border:1px solid #ddd} .muted{color:#777;font-size:.9em}
.stack{border:1px solid #ddd;border-radius:6px;padding:.5em 1em;margin:1em 0}
code{background:#f5f5f5;padding:0 .2em}
"""


def _img(path: Path, alt: str, width: int | None = None) -> str:
    if not path.is_file():
        return ""
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    w = f' style="max-width:{width}px"' if width else ""
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"{w}>'


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        return f"{v:.4g}"
    return html.escape(str(v))


def _table(df: pd.DataFrame, *, max_rows: int = 60) -> str:
    if df is None or not len(df):
        return '<p class="muted">(empty)</p>'
    head = "".join(
        f'<th class="{"l" if df[c].dtype == object else ""}">{html.escape(str(c))}</th>'
        for c in df.columns)
    rows = []
    for _, r in df.head(max_rows).iterrows():
        cells = "".join(
            f'<td class="{"l" if df[c].dtype == object else ""}">{_fmt(r[c])}</td>'
            for c in df.columns)
        rows.append(f"<tr>{cells}</tr>")
    more = (f'<p class="muted">... {len(df) - max_rows} more rows in the CSV</p>'
            if len(df) > max_rows else "")
    return f"<table><tr>{head}</tr>{''.join(rows)}</table>{more}"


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
    model = f" (sigma-weighted {model})" if model == "proliferation" else (f" ({model})" if model else "")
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
        parts.append('<p class="muted">Bars: this batch with Wilson 95 % intervals; diamonds: '
                     "the published pooled CEDH (Gibson et al.); lines: model steady states."
                     "</p>")
        parts.append(f'<div class="figs">{_img(summary / "cedh.png", "pooled CEDH")}'
                     f"{_table(cedh)}</div>")
        by_stack = _read_csv(summary / "cedh_by_stack.csv")
        if by_stack is not None and by_stack["stack"].nunique() > 1:
            wide = by_stack.pivot(index="stack", columns=C.N_NEIGHBORS, values=C.FRACTION)
            wide.columns = [f"{c} sides" for c in wide.columns]
            wide.insert(0, "cells", by_stack.groupby("stack")["cells"].first())
            parts.append("<h3>Per stack (fractions)</h3>" + _table(wide.reset_index()))
    sigma = _read_csv(summary / "sigma.csv")
    if sigma is not None:
        fit = _read_json(summary / "sigma_fit.json") or {}
        parts.append("<h2>Division rate sigma_n</h2>")
        parts.append(f"<p>{html.escape(_fit_line(fit))}</p>")
        parts.append(f'<div class="figs">{_img(summary / "sigma.png", "sigma_n")}'
                     f"{_table(sigma)}</div>")
    a_n = _read_csv(summary / "a_n.csv")
    if a_n is not None:
        parts.append("<h2>T1 transitions: a_n<sup>+</sup>, a_n<sup>-</sup></h2>")
        parts.append(f'<div class="figs">{_img(summary / "a_n.png", "a_n")}{_table(a_n)}</div>')
    models = _read_csv(summary / "models.csv")
    if models is not None:
        parts.append("<h2>Models</h2>")
        test = _read_json(summary / "lambda_test.json")
        if test:
            parts.append(f"<p><b>{html.escape(_lambda_line(test))}</b></p>")
        parts.append(_img(summary / "models.png", "model steady states"))
        title = "Fit to the pooled CEDH" if "l1" in models.columns else "Models run"
        parts.append(f"<h3>{title}</h3>" + _table(models))
        comp = _read_csv(summary / "comparison.csv")
        if comp is not None:
            parts.append("<h3>Per class (Pearson residuals)</h3>" + _table(comp))
        states = _read_csv(summary / "model_states.csv")
        if states is not None:
            wide = states.pivot(index="model", columns=C.N_NEIGHBORS, values=C.FRACTION)
            wide.columns = [f"{c} sides" for c in wide.columns]
            parts.append("<h3>Steady states</h3>" + _table(wide.reset_index()))
    sim = _read_csv(summary / "simulation.csv")
    if sim is not None:
        parts.append("<h2>Vertex simulations</h2>" + _table(sim))
        figs = "".join(_img(outdir / "simulations" / str(n) / "summary.png", f"simulation {n}",
                            700) for n in sim["simulation"])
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
        figs = "".join(_img(folder / f, f"{name} {f}", 520) for f in
                       ("overlay.png", "cedh.png", "sigma.png", "a_n.png"))
        if figs:
            parts.append(f'<div class="figs">{figs}</div>')
        fit = _read_json(folder / "sigma_fit.json")
        if fit:
            parts.append(f"<p>{html.escape(_fit_line(fit))}</p>")
        parts.append("</div>")

    t = _timings(manifest)
    if len(t):
        parts.append("<h2>Timings</h2>")
        per_stage = t.groupby("stage", sort=False).agg(
            runs=("cached", lambda s: int((~s).sum())), cache_hits=("cached", "sum"),
            seconds=("seconds", "sum")).reset_index()
        parts.append('<p class="muted">Seconds spent in this run (cached stages cost 0); '
                     "the full table is in manifest.json.</p>")
        parts.append(_table(per_stage))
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
    lines.append(f"stages: {runs} computed, {hits} taken from the cache")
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
