"""``python -m esrl.report PATH``: tables, figures and report.md for one run or a multirun.

    python -m esrl.report outputs/multirun/2026-01-01/12-00-00
    python -m esrl.report RUN_DIR -o /tmp/report --baseline Baseline --max-run-figures 4

PATH is a job directory (with metrics.json) or any directory above job directories (a multirun
sweep, or several). Writes into PATH/report (or -o): report.md, methods.md/.csv, the thesis
table the experiment names (or --table), table5.md/.csv for chapter 5 runs, figures/*.png.
Only the files the runs wrote are read; nothing in them is executed.
"""
from __future__ import annotations

import argparse
import logging
import sys
import time


def main(argv: list[str] | None = None) -> int:
    from esrl.report import tables
    from esrl.report.build import ReportError, build_report

    ap = argparse.ArgumentParser(prog="python -m esrl.report", description=__doc__.split("\n")[0])
    ap.add_argument("path", metavar="PATH", help="a run directory or a multirun (sweep) directory")
    ap.add_argument("-o", "--output", help="output directory (default: PATH/report)")
    ap.add_argument("--baseline", help="method the P_alg/T_alg columns compare with (a method label "
                                       "such as Baseline, or a row name); default: meta.baseline of "
                                       "the config, else Baseline")
    ap.add_argument("--table", action="append", choices=sorted(tables.TABLES),
                    help="thesis table to build (repeatable); default: the one the experiment names")
    ap.add_argument("--max-run-figures", type=int, default=12, metavar="N",
                    help="draw per-run figures for the first N runs (default 12; -1: all)")
    ap.add_argument("--no-figures", action="store_true", help="tables and report.md only")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    t0 = time.perf_counter()
    try:
        report = build_report(args.path, args.output, baseline=args.baseline, table_names=args.table,
                              max_run_figures=args.max_run_figures, figures=not args.no_figures)
    except (ReportError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {report} in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
