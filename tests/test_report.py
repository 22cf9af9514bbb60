"""The batch report: a self-contained HTML page and the terminal summary."""

from __future__ import annotations

import base64
import html
import json
import os
import re
import shutil
import sys
from pathlib import Path

import pytest

from segtopo import pipeline, report

sys.path.insert(0, os.fspath(Path(__file__).resolve().parent))
import _pipeline_data as D  # noqa: E402


@pytest.fixture(scope="module")
def batch_with_figures(tmp_path_factory):
    """Two raw images and one time-lapse, with figures and models, run with one worker."""
    root = tmp_path_factory.mktemp("report")
    scene = D.batch(root, n_images=2, n_timelapses=1, figures=True)
    out = root / "out"
    res = pipeline.run_batch(scene, out, workers=1)
    assert res.exit_code == 0, res.manifest["stacks"]
    return scene, out, res


def test_report_embeds_every_figure_and_needs_no_other_file(batch_with_figures):
    _, out, res = batch_with_figures
    text = (out / "report.html").read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>") and text.rstrip().endswith("</html>")
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    pngs = [p for p in out.rglob("*.png")]
    assert len(images) == len(pngs) >= 7  # 3 overlays, 3 CEDH, sigma, a_n, pooled ...
    assert all(base64.b64decode(i)[:8] == b"\x89PNG\r\n\x1a\n" for i in images)
    # nothing is loaded from elsewhere: no external src / href / stylesheet
    assert not re.search(r'(src|href)="(?!data:)', text)
    for name in res.manifest["stacks"]:
        assert name in text
    assert "Cell-edge distribution (pooled" in text and "Timings" in text
    assert "proliferation" in text and "gibson" in text
    if pipeline.stage_available("track") is None:
        assert "Division rate sigma_n" in text
        # this small movie has too few (confirmed) divisions for a fit: a warning instead
        fit = json.loads((out / "summary" / "sigma_fit.json").read_text())
        if fit["success"]:
            assert "lambda =" in text
        else:
            assert html.escape("WARNING: lambda not estimated: " + fit["message"]) in text


def test_figures_are_byte_identical_with_two_workers(tmp_path, batch_with_figures):
    scene, out, _ = batch_with_figures
    res = pipeline.run_batch(scene, tmp_path / "out", workers=2)
    assert res.exit_code == 0
    a, b = D.result_files(out), D.result_files(tmp_path / "out")
    assert a.keys() == b.keys() and any(k.endswith(".png") for k in a)
    assert [k for k in a if a[k] != b[k]] == []


def test_terminal_summary_gives_the_headline_numbers(batch_with_figures):
    _, out, res = batch_with_figures
    text = report.terminal_summary(out, res.manifest)
    assert text.splitlines()[0].startswith("finished: 3 of 3 stack(s) ok")
    cells = int(__import__("pandas").read_csv(out / "summary" / "cedh.csv")["cells"].iloc[0])
    assert f"pooled CEDH ({cells} interior cells)" in text
    assert "models: closest to the pooled CEDH is" in text
    assert str(out / "report.html") in text


def test_report_of_a_failed_stack_shows_its_error(tmp_path):
    manifest = {
        "scene": {"name": "broken batch", "source": "x.toml"},
        "status": "finished with failures",
        "failed": ["bad"],
        "seconds": 1.5,
        "scheduler": "in-process (1 worker)",
        "stacks": {"bad": {"status": "failed", "error": "segment: bad.tif: not a <TIFF>",
                           "kind": "raw", "n_frames": 1, "inputs": {}, "stages": {}}},
    }
    text = report.render_report(tmp_path, manifest)
    assert "Failed stacks" in text and "bad.tif: not a &lt;TIFF&gt;" in text
    assert "<TIFF>" not in text  # escaped
    summary = report.terminal_summary(tmp_path, manifest)
    assert "FAILED bad: segment: bad.tif" in summary and "0 of 1 stack(s) ok" in summary


def test_report_tables_fit_the_page_and_explain_infinite_statistics(batch_with_figures):
    _, out, _ = batch_with_figures
    text = (out / "report.html").read_text(encoding="utf-8")
    tables = text.count("<table>")
    assert tables >= 5 and text.count('<div class="tw"><table>') == tables  # all scroll
    cells = re.findall(r"<td[^>]*>(.*?)</td>", text)
    assert not [c for c in cells if c.strip() in ("inf", "-inf", "-0", "nan", "-0.0")]
    if "gibson" in text and "∞" in text:  # Gibson's model has no 4-sided cells
        assert "Why gibson shows ∞ and p = 0." in text
    assert "figures " in text and " s of the run" in text


def test_report_shows_the_time_of_cached_stages(tmp_path, batch_with_figures):
    scene, first, _ = batch_with_figures
    out = tmp_path / "out"
    shutil.copytree(first, out)  # a re-run of the same batch in a copy of its folder
    again = pipeline.run_batch(scene, out, workers=1)
    text = (out / "report.html").read_text(encoding="utf-8")
    assert all(s["cached"] for r in again.manifest["stacks"].values()
               for s in r["stages"].values())
    assert re.search(r"cached \(\d[\d.]* s when computed\)", text)
    assert "taken from the cache" in report.terminal_summary(out, again.manifest)


def test_timelapse_stack_has_an_animation_in_the_report(batch_with_figures):
    _, out, res = batch_with_figures
    gifs = list(out.rglob("timelapse.gif"))
    if pipeline.stage_available("track") is not None:
        pytest.skip("tracking is not available")
    assert len(gifs) == 1
    text = (out / "report.html").read_text(encoding="utf-8")
    assert text.count('src="data:image/gif;base64,') == 1 and "magenta rings" in text
