"""densephys.policies: the paper's balanced-random exploration and the slide-to-target planners,
as torchrl policies (tensordict modules)."""

from densephys.policies.exploration import BalancedRandomPolicy
from densephys.policies.planners import (ExploreThenPlan, FlowPlanner, InversePlanner, PushNetPlanner,
                                         SimulatedPlanner, make_planner, register_planner)

__all__ = ["BalancedRandomPolicy", "ExploreThenPlan", "FlowPlanner", "InversePlanner", "PushNetPlanner",
           "SimulatedPlanner", "make_planner", "register_planner"]
