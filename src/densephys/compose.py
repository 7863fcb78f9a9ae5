"""Config composition shared by the apps and the library.

Every config of a run, in an app or in the library (the experiment runner, the benchmarks), is
composed by :func:`compose` from the package data ``densephys.conf``; the command-line side
(``--help``, one-line errors) is :mod:`densephys.overrides`.
"""

from __future__ import annotations

from collections.abc import Sequence

from omegaconf import DictConfig

__all__ = ["compose"]

CONFIG_MODULE = "densephys.conf"


def compose(config_name: str = "config", overrides: Sequence[str] = ()) -> DictConfig:
    """Compose ``conf/<config_name>.yaml`` of the package data with hydra overrides, whatever
    state hydra's global instance is in (a typo raises hydra's error, naming the key)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        GlobalHydra.instance().clear()
    with initialize_config_module(CONFIG_MODULE, version_base="1.3"):
        return hydra_compose(config_name, overrides=list(overrides))
