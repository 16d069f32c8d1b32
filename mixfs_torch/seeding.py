"""Seeding in one visible place: every run has its own random streams.

Run ``r`` of a job with ``seed=s`` and ``first_run=f`` draws everything (its basis noise, its
training samples, its actions) from generators seeded by ``(s, f + r)``. A batched job of ``R``
runs therefore equals ``R`` single-run jobs with ``first_run = 0 .. R-1``, and two jobs with
different seeds never share a run.
"""

from __future__ import annotations

import numpy as np
import torch


def run_seed(seed: int, run: int, stream: int = 0) -> int:
    """A 63-bit seed for one run's stream, mixed from ``(seed, run, stream)``."""
    state = np.random.SeedSequence([seed, run, stream]).generate_state(2, dtype=np.uint32)
    return int(state[0]) << 31 ^ int(state[1])


def run_generators(seed: int, runs: int, first_run: int = 0,
                   stream: int = 0) -> list[torch.Generator]:
    """One CPU ``torch.Generator`` per run (CPU, so a seed draws the same numbers on any device)."""
    return [torch.Generator().manual_seed(run_seed(seed, first_run + r, stream))
            for r in range(runs)]


class RunStreams:
    """Uniform ``[0, 1)`` numbers, one stream per run, drawn in blocks and kept on the device.

    ``next(active)`` gives ``u [R]``; a run advances its own stream only where ``active`` is
    true, so a run's numbers do not depend on how many other runs share the batch.
    """

    def __init__(self, generators: list[torch.Generator], block: int = 4096,
                 dtype: torch.dtype = torch.float64, device: torch.device | str = "cpu") -> None:
        self.generators = generators
        self.block = block
        self.dtype = dtype
        self.device = torch.device(device)
        self.buffer = torch.stack([torch.rand(block, generator=g, dtype=torch.float64)
                                   for g in generators]).to(dtype=dtype, device=self.device)
        self.pointer = torch.zeros(len(generators), dtype=torch.long, device=self.device)
        self._since_refill = 0

    def next(self, active: torch.Tensor | None = None) -> torch.Tensor:
        if self._since_refill == self.block:
            self._refill()
        u = self.buffer.gather(1, self.pointer.unsqueeze(1)).squeeze(1)
        self.pointer += 1 if active is None else active.long()
        self._since_refill += 1
        return u

    def _refill(self) -> None:
        # each run consumed pointer[r] numbers: keep its rest and draw as many new ones
        used = self.pointer.tolist()
        rows = []
        for r, g in enumerate(self.generators):
            fresh = torch.rand(used[r], generator=g, dtype=torch.float64)
            rows.append(torch.cat([self.buffer[r, used[r]:].double().cpu(), fresh]))
        self.buffer = torch.stack(rows).to(dtype=self.dtype, device=self.device)
        self.pointer.zero_()
        self._since_refill = 0

    def state_dict(self) -> dict:
        return {"generators": [g.get_state() for g in self.generators], "buffer": self.buffer,
                "pointer": self.pointer, "since_refill": self._since_refill}

    def load_state_dict(self, state: dict) -> None:
        for g, s in zip(self.generators, state["generators"], strict=True):
            g.set_state(s)
        self.buffer = state["buffer"].to(dtype=self.dtype, device=self.device)
        self.pointer = state["pointer"].to(self.device)
        self._since_refill = int(state["since_refill"])
