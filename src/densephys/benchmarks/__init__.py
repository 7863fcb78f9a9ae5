"""densephys.benchmarks: the figures ``python -m densephys.bench`` prints.

- :mod:`~densephys.benchmarks.env`: the env, the collection, the physics, the planner, the data path;
- :mod:`~densephys.benchmarks.model`: the training step against this machine's convolution ceiling.
"""
