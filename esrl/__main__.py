"""``python -m esrl``: the Hydra application.

Plugins (built-in and third-party entry points) are imported before Hydra composes the config,
so their names work on the command line, in ``--help`` and in multirun sweeps.
"""
from __future__ import annotations

import logging
import sys

log = logging.getLogger("esrl")


def _task(cfg) -> float | None:
    from hydra.core.hydra_config import HydraConfig

    from esrl.pipeline import completed_results, run
    from esrl.registry import ConfigError

    job_dir = HydraConfig.get().runtime.output_dir
    if cfg.resume:
        done = completed_results(cfg, job_dir)
        if done is not None:
            log.info("resume: %s already holds complete results for this config; skipped", job_dir)
            return done.get("aggregate", {}).get("mean_return")
    try:
        _check_choices()
        out = run(cfg, job_dir)
    except ConfigError as e:
        # A bad configuration is the user's to fix: a clear message, no traceback.
        log.error("invalid configuration: %s", e)
        if HydraConfig.get().mode.name == "RUN":
            sys.exit(2)
        # In a sweep, record the refusal and let the other jobs run (the thesis itself skips
        # infeasible combinations, e.g. Grid on Magman5).
        from pathlib import Path

        from esrl.io.atomic import write_json_atomic

        write_json_atomic(Path(job_dir) / "metrics.json", {"status": "invalid", "error": str(e)})
        return None
    agg = out.get("aggregate", {})
    return agg.get("mean_return")


def _check_choices() -> None:
    """A chosen bench/combo/experiment/setup/env/reward that does not exist is an error (Hydra
    would skip the optional group silently)."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig

    from esrl.pipeline import check_optional_choices

    gh = GlobalHydra.instance()
    if not gh.is_initialized():  # (a launcher that does not carry Hydra's state into its workers)
        return
    check_optional_choices(dict(HydraConfig.get().runtime.choices), gh.config_loader())


def main() -> None:
    import hydra

    from esrl import registry
    from esrl.schema import register_schema

    register_schema()
    registry.load_all_plugins()
    app = hydra.main(version_base="1.3", config_path="pkg://esrl.conf", config_name="config")(_task)
    app()


if __name__ == "__main__":
    main()
