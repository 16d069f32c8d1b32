"""Dynamics and reward models, every parameter with the run dimension first."""

from mixfs_torch.models.base import DynamicsModel, Errors, Transition, constrain_columns
from mixfs_torch.models.mixfs import MixFS, MixFS3, UpdateRule
from mixfs_torch.models.reward import RewardModel
from mixfs_torch.models.simple import SimpleDynamics

__all__ = ["DynamicsModel", "Errors", "MixFS", "MixFS3", "RewardModel", "SimpleDynamics",
           "Transition", "UpdateRule", "constrain_columns"]
