"""The interaction vocabulary, as the env sees it: :mod:`densephys.actions` (re-exported here).

The vocabulary lives outside :mod:`densephys.envs` so that models and policies can import it
without loading the simulator.
"""

from densephys.actions import *  # noqa: F401,F403
from densephys.actions import __all__  # noqa: F401
