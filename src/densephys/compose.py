"""Command lines and config composition shared by the entry points.

``python -m densephys.train`` and ``python -m densephys.collect`` are ``@hydra.main`` apps;
``densephys.evaluate`` and ``densephys.oracle`` take the same ``key=value`` overrides through
:func:`check_overrides` (``--help``, and a one-line error for anything else) and :func:`compose`.
Every config of a run, in an app or in the library (the experiment runner, the benchmarks), is
composed by :func:`compose`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from omegaconf import DictConfig

__all__ = ["check_overrides", "compose"]

CONFIG_MODULE = "densephys.conf"


def check_overrides(args: list[str], doc: str | None) -> int | None:
    """Print ``doc`` for ``-h``/``--help`` (exit code 0) or refuse non-``key=value`` arguments (2).

    Returns:
        The exit code to return at once, or ``None`` when ``args`` are all hydra overrides.
    """
    if any(a in ("-h", "--help") for a in args):
        print(doc)
        return 0
    bad = [a for a in args if "=" not in a]
    if bad:
        print(f"error: arguments must be hydra overrides key=value, got {bad}", file=sys.stderr)
        return 2
    return None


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
