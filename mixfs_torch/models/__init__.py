"""Dynamics and reward models, every parameter with the run dimension first."""

from mixfs_torch.models.base import DynamicsModel, Transition, constrain_columns
from mixfs_torch.models.mixfs import MixFS, UpdateRule
from mixfs_torch.models.reward import RewardModel
from mixfs_torch.models.simple import SimpleDynamics

__all__ = ["DynamicsModel", "MixFS", "RewardModel", "SimpleDynamics", "Transition",
           "UpdateRule", "constrain_columns"]
