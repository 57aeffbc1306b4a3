"""Build a report (tables, figures, ``report.md``) from the files one run or a multirun wrote.

Only files the runs wrote are read: ``metrics.json``, ``.hydra/config.yaml``, ``hydra.yaml`` and
``overrides.yaml`` (YAML through OmegaConf's safe loader), ``trajectories.mcap`` (JSON payloads,
:mod:`esrl.io.mcap_log`), ``model.json`` (:mod:`esrl.models.serialization`, validated data, never
evaluated) and the numeric V files ``fuzzy_v.npz``/``fuzzy_bf_v.npz`` (``allow_pickle=False``).
Nothing read from them is executed; plugins (the env for contour plots) are built by name from
esrl's registry.

Tables
------
- The thesis table a multirun names (``hydra.callbacks.thesis_table.table`` of an experiment
  config, or ``hydra.runtime.choices.experiment``) or ``--table``: the functions of
  :mod:`esrl.report.tables`.
- Chapter 5 runs (``learner=trajopt`` or ``fitter=horizon``): per model rows D_m, S_m, mean and
  median return, mean and median optimality, H_m, plus the benchmark row (Tables 5.3/5.5/5.7).
- Always: ``methods``, one row per run labelled by its method, with P_alg/T_alg against the
  baseline method (``--baseline``, else ``meta.baseline`` of the config, else "Baseline") run on
  the same env and initial states.
"""
from __future__ import annotations

import csv
import io
import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from esrl.evaluation.metrics import performance_ratio, runtime_ratio
from esrl.report import tables

log = logging.getLogger(__name__)

REPORT_DIR = "report"
CH3_FITTERS = ("proxy", "gproxy")
CH5_TABLE = {"pendulum": "5.3", "magman": "5.5", "drone": "5.7"}


class ReportError(ValueError):
    """The report cannot be built (bad PATH, no runs); the message says why."""


@dataclass
class Run:
    """One job directory and what it wrote."""

    job_dir: Path
    metrics: dict[str, Any]
    config: DictConfig | None = None  # .hydra/config.yaml (unresolved), else the MCAP attachment
    hydra: dict[str, Any] = field(default_factory=dict)  # .hydra/hydra.yaml as plain data
    overrides: list[str] = field(default_factory=list)
    label: str = ""  # method label (table rows)
    name: str = ""  # unique display name
    slug: str = ""  # file-name-safe unique name
    resolved: dict[str, Any] = field(default_factory=dict)  # cache of :func:`resolved`

    @property
    def ok(self) -> bool:
        return self.metrics.get("status", "ok") == "ok"

    @property
    def benchmark(self) -> str:
        return str((self.metrics.get("meta") or {}).get("benchmark") or self.metrics.get("env") or "-")

    @property
    def returns(self) -> list[float]:
        return list(self.metrics["per_trajectory"]["return"])


# --- collecting ----------------------------------------------------------------------------------
def _load_yaml(path: Path) -> Any:
    # OmegaConf.load parses with a yaml.SafeLoader subclass: plain data, no object construction.
    return OmegaConf.load(path)


def _read_run(job_dir: Path, metrics: dict[str, Any]) -> Run:
    run = Run(job_dir=job_dir, metrics=metrics)
    hydra_dir = job_dir / ".hydra"
    try:
        if (hydra_dir / "config.yaml").exists():
            run.config = _load_yaml(hydra_dir / "config.yaml")
        if (hydra_dir / "hydra.yaml").exists():
            run.hydra = OmegaConf.to_container(_load_yaml(hydra_dir / "hydra.yaml"), resolve=False) or {}
        if (hydra_dir / "overrides.yaml").exists():
            run.overrides = [str(o) for o in _load_yaml(hydra_dir / "overrides.yaml")]
    except Exception as e:  # a damaged .hydra file costs the config-based parts only
        log.warning("%s: cannot read .hydra/ (%s); using metrics.json only", job_dir, e)
    if run.config is None and (job_dir / "trajectories.mcap").exists():
        from esrl.io import mcap_log

        try:
            text = mcap_log.read_config(job_dir / "trajectories.mcap")
            run.config = OmegaConf.create(text) if text else None
        except Exception as e:
            log.warning("%s: no config in trajectories.mcap (%s)", job_dir, e)
    run.label = method_label(metrics)
    return run


def find_runs(path: str | Path) -> tuple[list[Run], list[str]]:
    """Completed runs below ``path`` (a job directory or a multirun directory) and problems found.

    Raises ReportError when ``path`` does not exist or holds no metrics.json at all."""
    path = Path(path)
    if not path.exists():
        raise ReportError(f"PATH {str(path)!r} does not exist")
    if not path.is_dir():
        raise ReportError(f"PATH {str(path)!r} is not a directory (give a run or multirun directory)")
    problems: list[str] = []
    runs: list[Run] = []
    for m in tables.collect_runs(path):
        job_dir = Path(m.pop("job_dir"))
        if REPORT_DIR in job_dir.relative_to(path).parts:
            continue  # never read our own output
        run = _read_run(job_dir, m)
        if not run.ok:
            problems.append(f"{_rel(job_dir, path)}: status {run.metrics.get('status')!r}, left out of the tables")
            continue
        if "per_trajectory" not in m or "aggregate" not in m:
            problems.append(f"{_rel(job_dir, path)}: metrics.json has no per_trajectory/aggregate, left out")
            continue
        runs.append(run)
    # Jobs Hydra started that never wrote metrics.json (failed or still running)
    for hydra_dir in sorted(path.rglob(".hydra")):
        job = hydra_dir.parent
        if not (job / "metrics.json").exists() and REPORT_DIR not in job.relative_to(path).parts:
            problems.append(f"{_rel(job, path)}: no metrics.json (the job failed or did not finish)")
    if not runs:
        why = "; ".join(problems) if problems else "no metrics.json found below it"
        raise ReportError(f"PATH {str(path)!r} contains no completed esrl runs ({why})")
    _name_runs(runs, path)
    return runs, problems


def _rel(p: Path, root: Path) -> str:
    r = str(p.relative_to(root)) if p != root else "."
    return r


def method_label(m: dict[str, Any]) -> str:
    """Thesis-style method name of a run (chapter 3 names for proxy fitters, else tables')."""
    if m.get("fitter") in CH3_FITTERS and m.get("deriver") in tables.CH3_LABELS:
        return tables.CH3_LABELS[m["deriver"]]
    return tables.method_label(m)


def _name_runs(runs: list[Run], root: Path) -> None:
    """Unique names: the label, plus what tells runs of one label apart: the overrides they do
    not share when they come from one sweep (e.g. ``replicate=3``), else their job directory."""
    by_label: dict[tuple[str, str], list[Run]] = {}
    for r in runs:
        by_label.setdefault((r.benchmark, r.label), []).append(r)
    for (_, label), group in by_label.items():
        if len(group) == 1:
            group[0].name = label
            continue
        one_sweep = len({r.job_dir.parent for r in group}) == 1
        common = set.intersection(*(set(r.overrides) for r in group))
        extras = [", ".join(o for o in r.overrides if o not in common and not o.startswith(("hydra.", "deriver=")))
                  for r in group]
        by_overrides = one_sweep and all(extras) and len(set(extras)) == len(extras)
        for r, extra in zip(group, extras):
            r.name = f"{label} [{extra}]" if by_overrides else f"{label} ({_rel(r.job_dir, root)})"
    seen: dict[str, int] = {}
    for r in runs:
        if sum(x.name == r.name for x in runs) > 1:  # still ambiguous: name the job directory
            r.name = f"{r.name} ({_rel(r.job_dir, root)})"
        base = re.sub(r"[^A-Za-z0-9]+", "_", f"{r.label}_{_rel(r.job_dir, root)}").strip("_").lower() or "run"
        seen[base] = seen.get(base, 0) + 1
        r.slug = base if seen[base] == 1 else f"{base}_{seen[base]}"


# --- config helpers --------------------------------------------------------------------------------
def resolved(run: Run, key: str) -> Any:
    """``run.config[key]`` resolved to plain data (None if missing or not resolvable)."""
    if key in run.resolved:
        return run.resolved[key]
    value = None
    if run.config is not None and run.config.get(key) is not None:
        from esrl.schema import register_schema

        register_schema()  # the esrl_bf_grid resolver some configs use
        try:
            node = OmegaConf.select(run.config, key, throw_on_missing=True)
            value = OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else node
        except Exception as e:
            log.info("%s: %s cannot be resolved (%s)", run.job_dir, key, e)
    run.resolved[key] = value
    return value


def thesis_table_names(runs: list[Run]) -> dict[str, list[Run]]:
    """Thesis tables the runs' configs name (experiment configs set a thesis_table callback),
    each with the runs that name it."""
    found: dict[str, list[Run]] = {}
    for r in runs:
        h = r.hydra.get("hydra", r.hydra) if isinstance(r.hydra, dict) else {}
        cb = ((h.get("callbacks") or {}).get("thesis_table") or {}).get("table")
        choice = ((h.get("runtime") or {}).get("choices") or {}).get("experiment")
        for name in dict.fromkeys((cb, choice)):
            if isinstance(name, str) and name in tables.TABLES:
                found.setdefault(name, []).append(r)
    return found


def is_chapter5(run: Run) -> bool:
    return run.metrics.get("learner") == "trajopt" or run.metrics.get("fitter") == "horizon"


# --- the per-method table --------------------------------------------------------------------------
def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out = {}
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix.rstrip("."): repr(d)}


def _same_episodes(run: Run, base: Run) -> bool:
    """Both runs simulated the same env from the same initial states (P_alg pairs them)."""
    if run.metrics.get("env") != base.metrics.get("env") or len(run.returns) != len(base.returns):
        return False
    if run.config is None or base.config is None:
        return True  # only metrics.json: the env name and episode count are all we can compare
    for key in ("env",):
        if resolved(run, key) != resolved(base, key):
            return False
    ev_r, ev_b = resolved(run, "eval") or {}, resolved(base, "eval") or {}
    return all(ev_r.get(k) == ev_b.get(k) for k in ("n_initial_states", "initial_state_seed", "t_sim"))


def _matches(run: Run, name: str) -> bool:
    name = name.lower()
    return run.label.lower() == name or run.name.lower() == name


def baseline_name(runs: list[Run], given: str | None) -> str:
    if given:
        return given
    for r in runs:
        b = (r.metrics.get("meta") or {}).get("baseline")
        if isinstance(b, str) and b:
            return b
    return "Baseline"


def pair_baselines(runs: list[Run], baseline: str) -> dict[int, Run | None]:
    """For every run (by id), the baseline run it is compared with: one of the ``baseline``
    method on the same env and initial states; among several, the one whose config differs least."""
    candidates = [r for r in runs if _matches(r, baseline)]
    out: dict[int, Run | None] = {}
    for r in runs:
        ok = [b for b in candidates if _same_episodes(r, b)]
        if not ok:
            out[id(r)] = None
            continue
        fr = _flat(resolved(r, "env") or {}) | _flat({k: resolved(r, k) for k in ("learner", "seed")})

        def distance(b: Run) -> int:
            fb = _flat(resolved(b, "env") or {}) | _flat({k: resolved(b, k) for k in ("learner", "seed")})
            return 0 if b is r else 1 + sum(fr.get(k) != fb.get(k) for k in set(fr) | set(fb))
        out[id(r)] = min(ok, key=distance)
    return out


METHOD_COLUMNS = ("method", "benchmark", "job", "n_trajectories", "mean_return", "median_return",
                  "mean_final_distance", "success_percent", "P_alg", "T_alg", "baseline_job", "deriver",
                  "regressor", "fitter", "fitness", "mse", "coverage_percent", "horizon",
                  "mean_optimality_percent", "median_optimality_percent")


def _method_order(label: str) -> tuple[int, str]:
    order = list(tables.TABLE2_2) + [m for m in tables.TABLE3_2 if m not in tables.TABLE2_2]
    return (order.index(label) if label in order else len(order), label)


def methods_table(runs: list[Run], root: Path, baseline: str) -> tuple[str, list[dict[str, Any]]]:
    """One row per run: return, D, success, P_alg/T_alg against its paired baseline run."""
    pairs = pair_baselines(runs, baseline)
    rows = []
    for r in sorted(runs, key=lambda r: (r.benchmark, _method_order(r.label), r.name)):
        m, agg, per = r.metrics, r.metrics["aggregate"], r.metrics["per_trajectory"]
        base = pairs[id(r)]
        reg = m.get("regression") or {}
        row = {"method": r.name, "benchmark": r.benchmark, "job": _rel(r.job_dir, root),
               "n_trajectories": agg.get("n_trajectories"), "mean_return": agg.get("mean_return"),
               "median_return": agg.get("median_return"), "mean_final_distance": agg.get("mean_final_distance"),
               "success_percent": agg.get("success_percent"), "P_alg": None, "T_alg": None,
               "baseline_job": None if base is None else _rel(base.job_dir, root),
               "deriver": m.get("deriver"), "regressor": m.get("regressor"), "fitter": m.get("fitter"),
               "fitness": reg.get("fitness"), "mse": reg.get("mse"),
               "coverage_percent": tables._coverage_percent({**m, "job_dir": str(r.job_dir)}),
               "horizon": reg.get("horizon"),
               "mean_optimality_percent": agg.get("mean_optimality_percent"),
               "median_optimality_percent": agg.get("median_optimality_percent")}
        if base is not None:
            row["P_alg"] = performance_ratio(base.returns, per["return"])
            bt, rt = base.metrics["per_trajectory"].get("runtime_s"), per.get("runtime_s")
            if bt and rt:
                row["T_alg"] = runtime_ratio(bt, rt)
        rows.append(row)
    title = f"Runs by method: P_alg and T_alg against {baseline!r} on the same env and initial states"
    shown = [("method", None), ("benchmark", None), ("n_trajectories", None), ("mean_return", 2),
             ("median_return", 2), ("mean_final_distance", 4), ("success_percent", 1), ("P_alg", 2),
             ("T_alg", 2), ("baseline_job", None)]
    if any(row["fitness"] is not None for row in rows):
        shown += [("fitness", 4)]
    if any(row["coverage_percent"] is not None for row in rows):
        shown += [("coverage_percent", 1)]
    head = {"n_trajectories": "runs", "mean_return": "R_alg (mean)", "median_return": "median return",
            "mean_final_distance": "D_alg", "success_percent": "success [%]", "P_alg": "P_alg [%]",
            "T_alg": "T_alg [%]", "coverage_percent": "coverage [%]", "baseline_job": "vs baseline run"}
    lines = [title, "", "| " + " | ".join(head.get(k, k) for k, _ in shown) + " |", "|" + "---|" * len(shown)]
    for row in rows:
        lines.append("| " + " | ".join(cell(row[k], d) for k, d in shown) + " |")
    if any(row["baseline_job"] is None for row in rows):
        lines += ["", f"P_alg/T_alg '-': no {baseline!r} run on the same env and initial states "
                      f"(choose another with --baseline)."]
    return "\n".join(lines) + "\n", rows


def cell(v: Any, digits: int | None) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.{digits}f}" if digits is not None else f"{v:.4g}"
    return str(v).replace("|", "\\|")


# --- chapter 5 ----------------------------------------------------------------------------------------
def table5(runs: list[Run], root: Path) -> tuple[str, list[dict[str, Any]]]:
    """Tables 5.3/5.5/5.7: per model (run) D_m (mean unscaled distance over the position dims),
    S_m, mean/median return, mean/median optimality O and the horizon H_m; then the benchmark row:
    mean of D_m, S_m, mean return and mean O; median of the median return, median O and H_m
    (this reproduces the benchmark rows of Tables 5.3 and 5.5 from their model rows)."""
    groups: dict[str, list[Run]] = {}
    for r in runs:
        if is_chapter5(r):
            groups.setdefault(r.benchmark, []).append(r)
    rows: list[dict[str, Any]] = []
    lines: list[str] = []
    for bench, group in sorted(groups.items()):
        number = CH5_TABLE.get(str(group[0].metrics.get("env")), "5.x")
        lines += [f"Table {number} ({bench}): ESRL models and the benchmark row", "",
                  "| model | job | D_m | S_m [%] | mean R_m | median R_m | mean O_m [%] | median O_m [%] | H_m |",
                  "|" + "---|" * 9]
        group = sorted(group, key=lambda r: (r.metrics.get("seed", 0), str(r.job_dir)))
        model_rows = []
        for k, r in enumerate(group, 1):
            agg = r.metrics["aggregate"]
            row = {"benchmark": bench, "model": f"Model {k}", "job": _rel(r.job_dir, root),
                   "D_m": agg.get("mean_position_distance"), "S_m": agg.get("success_percent"),
                   "mean_R_m": agg.get("mean_return"), "median_R_m": agg.get("median_return"),
                   "mean_O_m": agg.get("mean_optimality_percent"), "median_O_m": agg.get("median_optimality_percent"),
                   "H_m": (r.metrics.get("regression") or {}).get("horizon")}
            model_rows.append(row)

        def stat(key, fn):
            v = [row[key] for row in model_rows if row[key] is not None]
            return float(fn(v)) if v else None
        bench_row = {"benchmark": bench, "model": "Benchmark", "job": None, "D_m": stat("D_m", np.mean),
                     "S_m": stat("S_m", np.mean), "mean_R_m": stat("mean_R_m", np.mean),
                     "median_R_m": stat("median_R_m", np.median), "mean_O_m": stat("mean_O_m", np.mean),
                     "median_O_m": stat("median_O_m", np.median), "H_m": stat("H_m", np.median)}
        for row in model_rows + [bench_row]:
            lines.append(f"| {row['model']} | {row['job'] or '-'} | {cell(row['D_m'], 5)} | {cell(row['S_m'], 1)} | "
                         f"{cell(row['mean_R_m'], 3)} | {cell(row['median_R_m'], 3)} | {cell(row['mean_O_m'], 2)} | "
                         f"{cell(row['median_O_m'], 2)} | {cell(row['H_m'], 1)} |")
        lines.append("")
        rows += model_rows + [bench_row]
    return "\n".join(lines), rows


# --- writing ------------------------------------------------------------------------------------------
def write_csv(path: Path, rows: list[dict[str, Any]], columns: tuple[str, ...] | None = None) -> Path:
    buf = io.StringIO()
    keys = list(columns) if columns else list(dict.fromkeys(k for r in rows for k in r))
    w = csv.DictWriter(buf, fieldnames=keys, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        # repr keeps every digit of a float, so the CSV holds exactly the numbers of metrics.json
        w.writerow({k: ("" if r.get(k) is None else repr(r[k]) if isinstance(r.get(k), float) else r[k])
                    for k in keys})
    _write_text(path, buf.getvalue())
    return path


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


@dataclass
class Section:
    title: str
    body: list[str] = field(default_factory=list)
    level: int = 2


def build_report(path: str | Path, out_dir: str | Path | None = None, *, baseline: str | None = None,
                 table_names: list[str] | None = None, max_run_figures: int = 12,
                 figures: bool = True) -> Path:
    """Write tables (.md/.csv), figures (PNG) and ``report.md`` into ``out_dir`` (default
    ``PATH/report``); returns the path of report.md."""
    root = Path(path)
    runs, problems = find_runs(root)
    out = Path(out_dir) if out_dir else root / REPORT_DIR
    out.mkdir(parents=True, exist_ok=True)
    notes = list(problems)
    sections: list[Section] = []

    # Tables -----------------------------------------------------------------------------------
    tsec = Section("Tables")
    # an explicit --table reads every run; a table named by an experiment reads that experiment's runs
    named = {n: runs for n in table_names} if table_names else thesis_table_names(runs)
    unknown = [n for n in named if n not in tables.TABLES]
    if unknown:
        raise ReportError(f"unknown table(s) {', '.join(unknown)}; available: {', '.join(tables.TABLES)}")
    for name, members in named.items():
        md, rows = tables.TABLES[name]([{**r.metrics, "job_dir": str(r.job_dir)} for r in members])
        _write_text(out / f"{name}.md", md)
        write_csv(out / f"{name}.csv", rows)
        tsec.body += [md, f"[{name}.csv]({name}.csv) · [{name}.md]({name}.md)", ""]
    if any(is_chapter5(r) for r in runs):
        md, rows = table5(runs, root)
        _write_text(out / "table5.md", md)
        write_csv(out / "table5.csv", rows)
        tsec.body += [md, "[table5.csv](table5.csv) · [table5.md](table5.md)", ""]
    base = baseline_name(runs, baseline)
    if baseline and not any(_matches(r, baseline) for r in runs):
        raise ReportError(f"--baseline {baseline!r} matches no run; methods present: "
                          f"{', '.join(sorted({r.label for r in runs}))}")
    md, rows = methods_table(runs, root, base)
    _write_text(out / "methods.md", md)
    write_csv(out / "methods.csv", rows, METHOD_COLUMNS)
    tsec.body += [md, "[methods.csv](methods.csv) · [methods.md](methods.md)", ""]
    sections.append(tsec)

    # Figures ------------------------------------------------------------------------------------
    if figures:
        from esrl.report import figures as figs

        fig_dir = out / "figures"
        fig_dir.mkdir(exist_ok=True)
        gsec = Section("Figures across runs")
        ordered = sorted(runs, key=lambda r: (r.benchmark, _method_order(r.label), r.name))
        p = figs.return_distributions(ordered, fig_dir / "returns_by_method.png")
        what = ("Return distributions per method (as Figure 4.5: one box per run, every trajectory a dot):"
                if len(ordered) > 1 else "Distribution of the trajectory returns:")
        gsec.body += [what, "", f"![returns by method](figures/{p.name})", ""]
        p = figs.fitness_vs_median_return(ordered, fig_dir / "fitness_vs_median_return.png")
        if p is not None:
            gsec.body += ["Fitted models: fitness against the median return (Figure 4.5):", "",
                          f"![fitness vs median return](figures/{p.name})", ""]
        sections.append(gsec)
        shown = ordered[:max_run_figures] if max_run_figures >= 0 else ordered
        if len(shown) < len(ordered):
            notes.append(f"per-run figures for the first {len(shown)} of {len(ordered)} runs "
                         f"(--max-run-figures {max_run_figures})")
        if shown:
            sections.append(Section("Runs", ["One section per run: its numbers, symbolic model and figures."]))
        for r in shown:
            sections.append(_run_section(r, root, fig_dir, figs, notes))
        if not any((r.job_dir / "model.json").exists() and "coverage" in (figs.model_info(r.job_dir)) for r in runs):
            notes.append("no coverage maps: no run saved coverage flags (only fitter=proxy/gproxy runs "
                         "store them, in model.json)")
    else:
        notes.append("figures not drawn (--no-figures)")

    # report.md ------------------------------------------------------------------------------------
    lines = [f"# esrl report: {root}", "",
             f"{len(runs)} completed run(s). Built by `python -m esrl.report` from the files the runs wrote.", ""]
    for s in sections:
        lines += [f"{'#' * s.level} {s.title}", "", *s.body, ""]
    if notes:
        lines += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    report = out / "report.md"
    _write_text(report, "\n".join(lines))
    return report


def _run_section(r: Run, root: Path, fig_dir: Path, figs, notes: list[str]) -> Section:
    """Per-run part of report.md: key numbers, the symbolic V in LaTeX, its figures."""
    m, agg = r.metrics, r.metrics["aggregate"]
    sec = Section(f"{r.name} (`{_rel(r.job_dir, root)}`)", level=3)
    what = [f"env={m.get('env')}", f"learner={m.get('learner')}", f"deriver={m.get('deriver')}"]
    if m.get("regressor"):
        what.append(f"regressor={m.get('regressor')} fitter={m.get('fitter')}")
    sec.body += [", ".join(what), "",
                 f"{agg.get('n_trajectories')} episodes: mean return {cell(agg.get('mean_return'), 2)}, "
                 f"median {cell(agg.get('median_return'), 2)}, D_alg {cell(agg.get('mean_final_distance'), 4)}, "
                 f"success {cell(agg.get('success_percent'), 1)} %", ""]
    data = figs.load_run_data(r)
    notes += [f"{r.name}: {n}" for n in data.notes]
    if data.symbolic is not None:
        what_v = "P (proxy-function)" if m.get("fitter") in CH3_FITTERS else "V"
        try:
            tex = data.symbolic.latex(digits=4)
        except Exception as e:  # display only
            tex = None
            notes.append(f"{r.name}: LaTeX of model.json failed ({e})")
        if tex is not None:
            tex_file = fig_dir.parent / f"model_{r.slug}.tex"
            _write_text(tex_file, tex + "\n")
            import sympy

            lhs = f"{what_v[0]}({', '.join(sympy.latex(v) for v in data.symbolic.symbols)})"
            names = data.state_names
            where = (" with " + ", ".join(f"{v} = {s}" for v, s in zip(data.symbolic.variable_names, names))
                     if len(names) == data.symbolic.n_vars and list(names) != list(data.symbolic.variable_names) else "")
            if len(tex) <= 6000:
                sec.body += [f"Symbolic {what_v} (model.json, constants to 4 digits){where}:", "", "$$",
                             f"{lhs} = {tex}", "$$", ""]
            else:
                sec.body += [f"Symbolic {what_v}: {len(tex)} characters of LaTeX, see "
                             f"[{tex_file.name}]({tex_file.name}).", ""]
    for kind, fn in (("trajectories", figs.trajectories_on_contours), ("V surface", figs.value_surface),
                     ("time series", figs.episode_time_series), ("coverage map", figs.coverage_map)):
        try:
            p, caption = fn(data, fig_dir / f"{kind.replace(' ', '_')}_{r.slug}.png")
        except Exception as e:  # one broken figure must not lose the whole report
            log.warning("%s: %s figure failed: %s", r.job_dir, kind, e)
            notes.append(f"{r.name}: {kind} figure failed ({type(e).__name__}: {e})")
            continue
        if p is None:
            if caption:
                notes.append(f"{r.name}: no {kind} figure: {caption}")
            continue
        sec.body += [f"{caption}", "", f"![{kind}](figures/{p.name})", ""]
    return sec
