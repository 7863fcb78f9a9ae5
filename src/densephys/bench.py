"""Benchmarks that print figures: ``python -m densephys.bench <name> [key=value ...]``.

- ``env``: interactions per second of the env against the bare simulator's floor, and a timed
  collection with 1 and 2 worker processes (:func:`densephys.benchmarks.env.env_benchmark`);
- ``physics``: what the interactions reveal about friction and mass (:mod:`densephys.envs.calibration`);
- ``planner``: milliseconds per planned slide of DensePhysNet's planner and of the simulated reference;
- ``data``: peak memory of one epoch of the streamed data path;
- ``model``: training throughput of the model against this machine's convolution ceiling
  (:mod:`densephys.benchmarks.model`); ``ddp=true``: 2 DDP ranks x 1 thread against 1 process x
  2 threads;
- ``explore``: seconds per information-seeking step by candidate and sample counts
  (:mod:`densephys.benchmarks.explore`).

Options are ``key=value`` (lists as ``key=[a,b]`` or one value ``key=a``), e.g.
``python -m densephys.bench env resolutions=64 worker_sequences=0`` or
``python -m densephys.bench model scales=cpu threads=2``;
``python -m densephys.bench <name> --help`` lists a benchmark's options and their defaults.
"""

from __future__ import annotations

import sys

from densephys.benchmarks.env import (DataOptions, EnvOptions, PhysicsOptions, PlannerOptions, data_benchmark,
                                      env_benchmark, physics_benchmark, planner_benchmark)
from densephys.benchmarks.explore import ExploreOptions, explore_benchmark
from densephys.benchmarks.model import ModelOptions, model_benchmark
from densephys.overrides import OptionError, options_help, parse_options

__all__ = ["BENCHMARKS", "main"]

BENCHMARKS = {
    "env": (EnvOptions, env_benchmark),
    "model": (ModelOptions, model_benchmark),
    "physics": (PhysicsOptions, physics_benchmark),
    "planner": (PlannerOptions, planner_benchmark),
    "data": (DataOptions, data_benchmark),
    "explore": (ExploreOptions, explore_benchmark),
}


def main(argv: list[str] | None = None) -> int:
    """``python -m densephys.bench <name> [key=value ...]``; returns the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in BENCHMARKS:
        print(f"error: benchmark {name!r}: expected one of {', '.join(BENCHMARKS)} "
              "(python -m densephys.bench <name> [key=value ...])", file=sys.stderr)
        return 2
    options, benchmark = BENCHMARKS[name]
    if any(a in ("-h", "--help") for a in rest):
        print(f"python -m densephys.bench {name} [key=value ...]; options (defaults):\n{options_help(options)}")
        return 0
    try:
        opts = parse_options(options, rest)
    except OptionError as e:
        print(f"error: {name}: {e}", file=sys.stderr)
        return 2
    benchmark(opts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
