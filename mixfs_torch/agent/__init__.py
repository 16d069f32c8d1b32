"""The learner: linear Q, the Dyna-MG planner, and the step that ties them together."""

from mixfs_torch.agent.agent import DynaAgent
from mixfs_torch.agent.dyna_mg import DynaMG, PlanOrder, fixed_transition_matrix
from mixfs_torch.agent.dyna_random import PLANNER_STREAM, DynaRandom
from mixfs_torch.agent.q import LinearQ

__all__ = ["PLANNER_STREAM", "DynaAgent", "DynaMG", "DynaRandom", "LinearQ", "PlanOrder",
           "fixed_transition_matrix"]
