"""densephys.analysis: what the representations and the data say about the objects' physics.

- :mod:`~densephys.analysis.probes`: the 30-way linear decoders (D_err), ridge read-outs, features;
- :mod:`~densephys.analysis.motion`: the exact-motion oracle (the dataset's own motions as features);
- :mod:`~densephys.analysis.silhouettes`: object masks from depth (OpenCV background subtraction);
- :mod:`~densephys.analysis.diagnostics`: a trained memory's gate, memory swap and loss split;
- :mod:`~densephys.analysis.observer`: the Bayesian ideal observer of friction and mass (what-if
  simulations) and the expected information gain of an interaction.
"""
