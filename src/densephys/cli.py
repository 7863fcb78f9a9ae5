"""Shared argument handling of the non-hydra.main entry points (``densephys.evaluate``, ``densephys.oracle``)."""

from __future__ import annotations

import sys

__all__ = ["check_overrides"]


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
