"""Tests of the ``segtopo model`` and ``segtopo fit`` subcommands."""

import json

import numpy as np
import pandas as pd
import pytest

from segtopo import models as M
from segtopo.cli import main

PUBLISHED = np.array([3, 25, 45, 20, 5, 1]) * 10


def run(capsys, argv):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def run_json(capsys, argv):
    code, out, err = run(capsys, argv)
    assert code == 0, err
    return json.loads(out)


def test_model_steady_state_json_interface(capsys):
    d = run_json(capsys, ["model", "proliferation", "--steady-state", "--param", "lambda=1",
                          "--json"])
    assert d["classes"] == [4, 5, 6, 7, 8, 9]
    np.testing.assert_allclose(d["p"], M.solve("proliferation", lambda_=1.0).p, atol=1e-15)
    assert d["success"] is True and d["residual"] <= 1e-10


def test_model_linear_and_classes(capsys):
    d = run_json(capsys, ["model", "proliferation", "--steady-state", "--json"])
    np.testing.assert_allclose(d["p"], [3 / 19, 6 / 19, 14 / 57, 8 / 57, 4 / 57, 4 / 57],
                               atol=1e-15)
    d = run_json(capsys, ["model", "gibson", "--steady-state", "--classes", "3", "12", "--json"])
    assert d["classes"] == list(range(3, 13)) and len(d["p"]) == 10


def test_model_sigma_table_t1_rates_and_ratio(capsys):
    d = run_json(capsys, ["model", "proliferation", "--steady-state", "--param",
                          "sigma=1,2,4,8,16,32", "--json"])
    np.testing.assert_allclose(d["p"], M.solve("proliferation", sigma=2.0 ** np.arange(6)).p)
    d = run_json(capsys, ["model", "t1", "--steady-state", "--param", "a_plus=1,1,1,1,1,1",
                          "--param", "a_minus=1,1,1,1,1,1", "--json"])
    np.testing.assert_allclose(d["p"], np.full(6, 1 / 6), atol=1e-15)
    d = run_json(capsys, ["model", "proliferation_t1", "--steady-state", "--param",
                          "t1_ratio=2", "lambda=1", "--json"])
    ref = M.solve("proliferation_t1", t1_ratio=2.0, lambda_=1.0)
    np.testing.assert_allclose(d["p"], ref.p, atol=1e-14)


def test_model_evolve(capsys):
    d = run_json(capsys, ["model", "proliferation", "--evolve", "2", "--initial",
                          "0,0,1,0,0,0", "--param", "lambda=1", "--json"])
    ref = M.solve("proliferation", lambda_=1.0, t=2.0, p0=[0, 0, 1, 0, 0, 0])
    np.testing.assert_allclose(d["p"], ref.p, atol=1e-12)
    assert d["t"] == 2.0 and d["success"] is True
    d = run_json(capsys, ["model", "t1", "--evolve", "1", "--initial", "0,0,2,0,0,0",
                          "--normalise", "--times", "5", "--json"])
    assert d["times"][0] == 0 and d["times"][-1] == 1.0 and len(d["trajectory"]) == len(d["times"])


def test_model_table_and_outputs(capsys, tmp_path):
    code, out, _ = run(capsys, ["model", "t1", "--param", "law=edge", "-o", str(tmp_path)])
    assert code == 0
    assert "fraction" in out and "residual" in out
    table = pd.read_csv(tmp_path / "model.csv")
    assert list(table.columns) == ["n_neighbors", "fraction"]
    np.testing.assert_allclose(table["fraction"], M.solve("t1", law="edge").p, atol=1e-15)
    assert (tmp_path / "model.png").stat().st_size > 1000
    assert json.loads((tmp_path / "model.json").read_text())["success"] is True


@pytest.mark.parametrize("argv,match", [
    (["model", "prolif"],
     "unknown model 'prolif'.*'proliferation', 'gibson', 't1', 'proliferation_t1'"),
    (["model", "proliferation", "--param", "lamda=1"],
     "unknown key.*'lamda'.*valid keys are: lambda"),
    (["model", "proliferation", "--param", "sigma=1,-1,1,1,1,1"], "negative"),
    (["model", "proliferation", "--param", "sigma=1,nan,1,1,1,1"], "NaN"),
    (["model", "proliferation", "--param", "sigma=0,0,0,0,0,0"], "all zeros"),
    (["model", "t1", "--param", "a_plus=1,1"], "one value per class"),
    (["model", "proliferation", "--param", "lambda"], "KEY=VALUE"),
    (["model", "proliferation", "--evolve", "5", "--initial", "0,0,1,0,0,0.5"],
     "sums to 1.5, not 1.*--normalise"),
    (["model", "proliferation", "--evolve", "5"], "needs --initial"),
    (["model", "proliferation", "--evolve", "5", "--initial", "0,1"], "has 2 values"),
    (["model", "proliferation", "--evolve", "5", "--initial", "a,b"], "comma-separated numbers"),
    (["model", "proliferation", "--classes", "4", "5"], "classes must satisfy"),
])
def test_model_bad_input_exits_2(capsys, argv, match):
    code, _, err = run(capsys, argv)
    assert code == 2
    assert err.startswith("segtopo model: error:")
    import re

    assert re.search(match, err), err


def write_cedh(path, counts, classes=(4, 9)):
    n = np.arange(classes[0], classes[1] + 1)
    t = pd.DataFrame({"frame": -1, "n_neighbors": n, "count": counts})
    t["fraction"] = t["count"] / t["count"].sum()
    t.to_csv(path, index=False)
    return path


def test_fit_end_to_end(capsys, tmp_path):
    cedh = write_cedh(tmp_path / "cedh.csv", PUBLISHED)
    sigma = tmp_path / "sigma_fit.json"
    sigma.write_text(json.dumps({"lambda": 1.0, "lambda_se": 0.2, "A": 0.01}))
    out_dir = tmp_path / "fit"
    code, out, err = run(capsys, ["fit", str(cedh), "--sigma-fit", str(sigma), "-o", str(out_dir)])
    assert code == 0, err
    assert "lambda =" in out and "AIC" in out and "consistent" in out
    report = json.loads((out_dir / "fit.json").read_text())
    assert 0.6 < report["fit"]["value"] < 1.6
    assert report["lambda_comparison"]["consistent"] is True
    table = pd.read_csv(out_dir / "comparison.csv")
    assert {"n_neighbors", "count", "fraction", "ci_low", "ci_high", "gibson"} <= set(table.columns)
    assert (out_dir / "fit.png").stat().st_size > 1000
    assert len(pd.read_csv(out_dir / "distribution_fits.csv")) == 2


def test_fit_json_and_t1_model(capsys, tmp_path):
    cedh = write_cedh(tmp_path / "cedh.csv", PUBLISHED)
    d = run_json(capsys, ["fit", str(cedh), "--model", "t1", "--json"])
    assert d["fit"]["parameter"] == "gamma" and np.isfinite(d["fit"]["value"])


@pytest.mark.parametrize("kind,match", [
    ("missing", r"no row for class\(es\) \[7\]"),
    ("model", "unknown model 'vertex'"),
    ("sigma_keys", "lacks key.*lambda_se"),
    ("sigma_json", "not valid JSON"),
    ("nofile", "no such file"),
])
def test_fit_bad_input_exits_2(capsys, tmp_path, kind, match):
    cedh = write_cedh(tmp_path / "cedh.csv", PUBLISHED)
    argv = ["fit", str(cedh)]
    if kind == "missing":
        t = pd.read_csv(cedh)
        t[t.n_neighbors != 7].to_csv(cedh, index=False)
    elif kind == "model":
        argv += ["--model", "vertex"]
    elif kind == "sigma_keys":
        (tmp_path / "s.json").write_text(json.dumps({"lambda": 1.0}))
        argv += ["--sigma-fit", str(tmp_path / "s.json")]
    elif kind == "sigma_json":
        (tmp_path / "s.json").write_text("{lambda: 1")
        argv += ["--sigma-fit", str(tmp_path / "s.json")]
    else:
        argv = ["fit", str(tmp_path / "absent.csv")]
    code, _, err = run(capsys, argv)
    assert code == 2
    import re

    assert re.search(match, err), err
