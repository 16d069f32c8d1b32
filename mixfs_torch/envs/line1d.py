"""The 1-D system of section 4 (eq. 12), used to measure how well a model predicts."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from mixfs_torch.rules import check_args


class Line1D:
    """``x' = clip(slope x + offset, low, high)`` with one action (eq. 12).

    Training states are drawn from ``U(sample_low, sample_high)``; the evaluation grid runs from
    ``sample_low`` to ``sample_high`` in steps of ``grid_step`` (251 points by default).
    """

    n_actions = 1
    state_dim = 1

    def __init__(self, slope: float = 1.2, offset: float = 0.5, low: float = -1.0,
                 high: float = 2.0, sample_low: float = -2.5, sample_high: float = 2.5,
                 grid_step: float = 0.02) -> None:
        from mixfs_torch.schema import Line1DSystemConfig  # the rule of every argument

        check_args(Line1DSystemConfig, slope=slope, offset=offset, low=low, high=high,
                   sample_low=sample_low, sample_high=sample_high, grid_step=grid_step)
        self.slope, self.offset, self.low, self.high = slope, offset, low, high
        self.sample_low, self.sample_high, self.grid_step = sample_low, sample_high, grid_step

    def settings(self) -> dict[str, float | str]:
        """The system's name and constants (``metrics.json``'s ``task``)."""
        return {"env": "line1d", "slope": self.slope, "offset": self.offset, "low": self.low,
                "high": self.high, "sample_low": self.sample_low,
                "sample_high": self.sample_high, "grid_step": self.grid_step}

    def step(self, x: torch.Tensor) -> torch.Tensor:
        """The next state, elementwise, for states of any shape."""
        return (self.slope * x + self.offset).clamp(self.low, self.high)

    def sample_states(self, generators: Sequence[torch.Generator], n: int,
                      dtype: torch.dtype = torch.float64,
                      device: torch.device | str = "cpu") -> torch.Tensor:
        """``[R, n, 1]`` training states, run ``r`` drawing from ``generators[r]``."""
        u = torch.stack([torch.rand(n, 1, generator=g, dtype=torch.float64) for g in generators])
        x = self.sample_low + (self.sample_high - self.sample_low) * u
        return x.to(dtype=dtype, device=device)

    def evaluation_grid(self, dtype: torch.dtype = torch.float64,
                        device: torch.device | str = "cpu") -> torch.Tensor:
        """``[P, 1]`` evaluation states ``sample_low, sample_low + grid_step, ..., sample_high``."""
        points = round((self.sample_high - self.sample_low) / self.grid_step) + 1
        x = self.sample_low + self.grid_step * torch.arange(points, dtype=torch.float64)
        return x.unsqueeze(-1).to(dtype=dtype, device=device)
