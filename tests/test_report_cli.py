"""``python -m esrl.report``: a report built from a small real multirun (Table 3.2 experiment,
tiny settings) has the expected rows and numbers, valid links and valid, non-trivial PNGs."""
from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from esrl.report import build
from esrl.report.__main__ import main as report_main

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# Table 3.2's four derivers on one proxy fit each; tiny: 3 initial states, 0.5 s, 11x11 grid
SWEEP = ["-m", "experiment=table3_2", "regressor.generations=30", "eval.n_initial_states=3", "eval.t_sim=0.5",
         "learner.counts=[11,11]", "sr_data.counts=[11,11]"]
LABELS = {"fuzzy_baseline": "Baseline", "raw": "Raw", "hybrid": "Hybrid", "hybridgrid": "HybridGrid"}


def _env():
    return {**os.environ, "ESRL_PROGRESS_BAR": "0"}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    out = subprocess.run([sys.executable, "-m", "esrl", *SWEEP, f"hydra.sweep.dir={tmp}/sweep"], cwd=tmp,
                         env=_env(), capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    rep = subprocess.run([sys.executable, "-m", "esrl.report", str(tmp / "sweep")], cwd=tmp, env=_env(),
                         capture_output=True, text=True, timeout=300)
    assert rep.returncode == 0, rep.stderr[-3000:]
    assert "report.md" in rep.stdout
    return tmp / "sweep"


def _jobs(sweep: Path) -> dict[str, dict]:
    """metrics.json of every job, by method label (read independently of esrl.report)."""
    jobs = {}
    for p in sorted(sweep.glob("*/metrics.json")):
        m = json.loads(p.read_text())
        m["job"] = p.parent.name
        jobs[LABELS[m["deriver"]]] = m
    return jobs


def test_methods_table_numbers_match_metrics(sweep):
    jobs = _jobs(sweep)
    assert set(jobs) == set(LABELS.values())
    with open(sweep / "report" / "methods.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert sorted(r["method"] for r in rows) == sorted(LABELS.values())  # one row per method
    base = jobs["Baseline"]["per_trajectory"]
    for row in rows:
        per = jobs[row["method"]]["per_trajectory"]
        ret = np.array(per["return"])
        assert row["job"] == jobs[row["method"]]["job"]
        assert int(row["n_trajectories"]) == len(ret) == 3
        assert float(row["mean_return"]) == pytest.approx(ret.mean(), rel=1e-12)
        assert float(row["median_return"]) == pytest.approx(np.median(ret), rel=1e-12)
        assert float(row["mean_final_distance"]) == pytest.approx(np.mean(per["final_distance"]), rel=1e-12)
        assert float(row["success_percent"]) == pytest.approx(100 * np.mean(per["success"]))
        # P_alg = mean_j p_baseline^j / p_alg^j * 100 %, T_alg = mean_j t_alg^j / t_baseline^j * 100 %
        assert float(row["P_alg"]) == pytest.approx(100 * np.mean(np.array(base["return"]) / ret), rel=1e-12)
        assert float(row["T_alg"]) == pytest.approx(
            100 * np.mean(np.array(per["runtime_s"]) / np.array(base["runtime_s"])), rel=1e-12)
        assert row["baseline_job"] == jobs["Baseline"]["job"]
    md = (sweep / "report" / "methods.md").read_text()
    for label, m in jobs.items():
        line = next(l for l in md.splitlines() if l.startswith(f"| {label} |"))
        assert f"{m['aggregate']['mean_return']:.2f}" in line


def test_thesis_table_named_by_the_experiment(sweep):
    jobs = _jobs(sweep)
    md = (sweep / "report" / "table3_2.md").read_text()
    assert md.startswith("Table 3.2")
    assert f"| Average return | {jobs['Baseline']['aggregate']['mean_return']:.2f} |" in md
    with open(sweep / "report" / "table3_2.csv", newline="") as f:
        rows = {r["method"]: r for r in csv.DictReader(f)}
    assert set(rows) == set(LABELS.values())
    raw = np.array(jobs["Raw"]["per_trajectory"]["return"])
    expect = 100 * np.mean(np.array(jobs["Baseline"]["per_trajectory"]["return"]) / raw)
    assert float(rows["Raw"]["average_P_r"]) == pytest.approx(expect, rel=1e-12)


def test_report_md_links_and_latex(sweep):
    out = sweep / "report"
    text = (out / "report.md").read_text()
    links = re.findall(r"\]\(([^)]+)\)", text)
    assert len(links) >= 10
    for link in links:
        assert (out / link).is_file(), link
    assert "$$" in text and "P(x_{1}, x_{2}) =" in text  # the proxy-function in LaTeX
    for kind in ("trajectories", "coverage_map", "time_series", "V_surface"):
        assert any(f"figures/{kind}_" in l for l in links), kind
    assert "figures/returns_by_method.png" in links


def test_figures_are_valid_nontrivial_pngs(sweep):
    import matplotlib.image

    pngs = sorted((sweep / "report" / "figures").glob("*.png"))
    # 4 runs x (trajectories, V surface, time series) + a coverage map per proxy run (the
    # fuzzy_baseline job runs no regression, so it has no proxy coverage) + 2 across runs
    assert len(pngs) == 4 * 3 + 3 + 2, [p.name for p in pngs]
    assert not any(p.name.startswith("coverage_map_baseline") for p in pngs)
    for p in pngs:
        data = p.read_bytes()
        assert data.startswith(PNG_SIGNATURE), p.name
        assert len(data) > 8000, p.name
        img = matplotlib.image.imread(p)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200, p.name
        rgb = np.round(img[..., :3] * 255).astype(np.uint32)
        colours = np.unique((rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2])
        assert len(colours) > 20, p.name  # not a blank (single-colour) image


def test_baseline_option_and_no_figures(sweep, tmp_path):
    report = build.build_report(sweep, tmp_path / "rep", baseline="Raw", figures=False)
    with open(report.parent / "methods.csv", newline="") as f:
        rows = {r["method"]: r for r in csv.DictReader(f)}
    assert float(rows["Raw"]["P_alg"]) == pytest.approx(100.0)
    jobs = _jobs(sweep)
    raw, base = (np.array(jobs[k]["per_trajectory"]["return"]) for k in ("Raw", "Baseline"))
    assert float(rows["Baseline"]["P_alg"]) == pytest.approx(100 * np.mean(raw / base), rel=1e-12)
    assert not (report.parent / "figures").exists()
    with pytest.raises(build.ReportError, match="matches no run"):
        build.build_report(sweep, tmp_path / "rep2", baseline="Cheby", figures=False)


def test_bad_path_exits_nonzero_with_message(tmp_path, capsys):
    missing = tmp_path / "no_such_dir"
    assert report_main([str(missing)]) != 0
    err = capsys.readouterr().err
    assert "does not exist" in err and str(missing) in err
    empty = tmp_path / "empty"
    (empty / "job" / ".hydra").mkdir(parents=True)
    assert report_main([str(empty)]) != 0
    err = capsys.readouterr().err
    assert "contains no completed esrl runs" in err and "no metrics.json" in err


def test_bad_path_subprocess(tmp_path):
    out = subprocess.run([sys.executable, "-m", "esrl.report", str(tmp_path / "nope")], env=_env(),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "does not exist" in out.stderr


def test_chapter5_table_benchmark_row(tmp_path):
    """Per model rows and the benchmark row (means of D, S, mean R, mean O; medians of median R,
    median O and H), as in Tables 5.3/5.5/5.7."""
    runs = []
    for k, (d, mr, medr, mo, medo, h) in enumerate([(0.002, -1061.7, -979.2, 99.95, 97.63, 17),
                                                    (0.001, -1067.1, -991.4, 96.57, 96.56, 17),
                                                    (0.037, -1141.7, -1002.3, 92.99, 95.39, 18)]):
        m = {"env": "pendulum", "learner": "trajopt", "fitter": "horizon", "deriver": "rspd", "seed": k,
             "meta": {"benchmark": "pendulum"}, "regression": {"horizon": h},
             "aggregate": {"mean_position_distance": d, "success_percent": 100.0, "mean_return": mr,
                           "median_return": medr, "mean_optimality_percent": mo,
                           "median_optimality_percent": medo},
             "per_trajectory": {"return": [mr]}}
        runs.append(build.Run(job_dir=tmp_path / str(k), metrics=m))
    md, rows = build.table5(runs, tmp_path)
    assert md.startswith("Table 5.3")
    assert [r["model"] for r in rows] == ["Model 1", "Model 2", "Model 3", "Benchmark"]
    b = rows[-1]
    assert b["D_m"] == pytest.approx(np.mean([0.002, 0.001, 0.037]))
    assert b["mean_R_m"] == pytest.approx(np.mean([-1061.7, -1067.1, -1141.7]))
    assert b["median_R_m"] == pytest.approx(-991.4)
    assert b["median_O_m"] == pytest.approx(96.56)
    assert b["H_m"] == 17
