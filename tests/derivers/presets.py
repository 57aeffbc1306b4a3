"""The experiment presets as the CLI composes them, for the deriver tests (imported as a plain
module, like quadratic_v)."""
import esrl


def compose_experiment(name: str):
    """The resolved config of ``python -m esrl experiment=<name>``."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    from esrl.schema import register_schema

    register_schema()
    esrl.registry.load_all_plugins()
    GlobalHydra.instance().clear()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        c = compose("config", overrides=[f"experiment={name}"])
    GlobalHydra.instance().clear()
    OmegaConf.resolve(c)
    return c
