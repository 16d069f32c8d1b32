"""A dynamics model and a planner of one's own, as the README's "Your own model or planner"
shows them: a job runs each by its class path (``model._target_=own_model_example.HalfMatrix``,
``planner._target_=own_model_example.OnePop``), on the default path as on ``kernels=torch``."""

from __future__ import annotations

import torch

from mixfs_torch.agent import DynaMG
from mixfs_torch.models import MixFS


class HalfMatrix(MixFS):
    """MixFS whose planner sees every transition matrix halved: it learns as MixFS does, and
    plans as if each successor were reached half as often."""

    def transition_matrix(self, action: int | None = None, transposed: bool = False,
                          lazy: bool = False) -> torch.Tensor | None:
        F = super().transition_matrix(action, transposed, lazy)
        return None if F is None else F / 2


class OnePop(DynaMG):
    """Dyna-MG that pops at most one feature per real step, whatever ``n_plan`` says."""

    def plan(self, theta: torch.Tensor, transition_matrix, b: torch.Tensor,
             active: torch.Tensor) -> None:
        n_plan, self.n_plan = self.n_plan, 1
        try:
            super().plan(theta, transition_matrix, b, active)
        finally:
            self.n_plan = n_plan
