"""densephys.policies: the paper's balanced-random exploration and the slide-to-target planners,
as torchrl policies (tensordict modules), and information-seeking exploration."""

from densephys.policies.exploration import BalancedRandomPolicy
from densephys.policies.information import InformationSeekingPolicy
from densephys.policies.planners import (ExploreThenPlan, FlowPlanner, InversePlanner, PushNetPlanner,
                                         SimulatedPlanner, make_planner, register_planner)

__all__ = ["BalancedRandomPolicy", "InformationSeekingPolicy", "ExploreThenPlan", "FlowPlanner", "InversePlanner", "PushNetPlanner",
           "SimulatedPlanner", "make_planner", "register_planner"]
