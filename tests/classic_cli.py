"""Shared test helpers.

The app's default run is chapter 5's ESRL pipeline (trajectory optimisation + SNGP + RSPD),
which takes minutes. Most end-to-end tests exercise the app's machinery (files, sweeps, errors)
and use the classic quick pipeline instead: fuzzy V-iteration + Baseline with the env's own
reward and defaults. ``classic`` adds those group choices unless the test picks them itself.
"""
from __future__ import annotations

#: fuzzy V-iteration + Baseline, no symbolic regression, the env's built-in reward and defaults
CLASSIC = ["learner=fuzzy_vi", "~regressor", "~fitter", "deriver=baseline", "~env/reward", "~setup"]


def classic(args) -> list[str]:
    """``args`` for ``python -m esrl`` / ``compose`` with the CLASSIC choices the test did not make.

    A bench or experiment preset makes its own choices, so nothing is added then; with a combo
    the combo's regressor and fitter are kept.
    """
    args = list(args)
    keys = {a.split("=", 1)[0].lstrip("+~") for a in args if not a.startswith("-")}
    if keys & {"bench", "experiment"}:
        return args
    added = []
    for item in CLASSIC:
        key = item.split("=", 1)[0].lstrip("~")
        if key in keys or ("combo" in keys and key in ("regressor", "fitter")):
            continue
        added.append(item)
    # flags (-m, --help) first, as argparse wants them; the test's own overrides last, so its
    # sweep parameters stay the last overrides of a job (the sweep index shows them)
    flags = [a for a in args if a.startswith("-")]
    return flags + added + [a for a in args if not a.startswith("-")]
