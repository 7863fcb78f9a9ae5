"""densephys.policies: exploration and planning policies (torchrl-style tensordict modules)."""

from densephys.policies.exploration import BalancedRandomPolicy

__all__ = ["BalancedRandomPolicy"]
