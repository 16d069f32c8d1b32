"""The autograd rule's optimizers: torch.optim's SGD, Adam and RMSprop, one slice at a time.

A MixFS step on a transition touches only the taken action's parameters of each run: the slice
``(r, a_r)`` of every ``[R, A, ...]`` tensor. Each optimizer here applies torch.optim's rule to
those slices alone (its defaults: no weight decay, no momentum, no AMSGrad, not centered), and
keeps its state per slice:

- ``sgd``: ``p -= lr g``. With ``lr = alpha`` it is the plain autograd rule (one SGD step of size
  ``alpha``), bit for bit.
- ``adam``: ``m = b1 m + (1 - b1) g``, ``v = b2 v + (1 - b2) g^2``, each slice with its own
  step count ``t``, and ``p -= lr / (1 - b1^t) m / (sqrt(v) / sqrt(1 - b2^t) + eps)``.
- ``rmsprop``: ``v = rho v + (1 - rho) g^2``, ``p -= lr g / (sqrt(v) + eps)``.

The moments of a slice move only when its action is taken in its run (a lazy optimizer, as
``torch.optim.SparseAdam`` is for sparse gradients): an action not taken for a while does not
have its moments decayed, and its next step is bias-corrected by its own count. A run that waits
(``active`` false) changes nothing, state included. The state lives in the model's buffers
(``_optim_<state>_<name>``, ``[R, A, ...]``), so it goes into checkpoints with the model.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from mixfs_torch.choices import Optimizer


class SliceOptimizer:
    """Steps ``model``'s parameters ``names`` on the slices ``pairs`` (``r A + a_r``).

    Args:
        model: the module that owns the parameters and gets the state buffers.
        names: the parameters it steps.
        kind: ``sgd``, ``adam`` or ``rmsprop``.
        lr: the learning rate.
        betas: Adam's ``(b1, b2)``.
        eps: Adam's and RMSprop's ``eps``.
        rms_decay: RMSprop's smoothing constant (torch's ``alpha``).
    """

    def __init__(self, model: nn.Module, names: Sequence[str], kind: Optimizer | str,
                 lr: float, betas: Sequence[float] = (0.9, 0.999), eps: float = 1e-8,
                 rms_decay: float = 0.99) -> None:
        self.model, self.names, self.kind = model, tuple(names), Optimizer(kind)
        self.lr, self.eps, self.rms_decay = float(lr), float(eps), float(rms_decay)
        self.betas = (float(betas[0]), float(betas[1]))
        for name in self.names:
            p = getattr(model, name)
            for state in self._state_names():
                model.register_buffer(self._buffer(state, name), torch.zeros_like(p.data))
        if self.kind is Optimizer.adam:
            p = getattr(model, self.names[0])
            model.register_buffer("_optim_steps", torch.zeros(p.shape[:2], dtype=torch.long,
                                                              device=p.device))

    def _state_names(self) -> tuple[str, ...]:
        return {Optimizer.sgd: (), Optimizer.adam: ("m", "v"),
                Optimizer.rmsprop: ("v",)}[self.kind]

    @staticmethod
    def _buffer(state: str, name: str) -> str:
        return f"_optim_{state}_{name}"

    def _flat(self, name: str) -> torch.Tensor:
        t = getattr(self.model, name)
        return t.view(-1, *t.shape[2:])

    @torch.no_grad()
    def step(self, pairs: torch.Tensor, grads: dict[str, torch.Tensor], active: torch.Tensor,
             rates: dict[str, float] | None = None) -> None:
        """One step of every active run's slice ``pairs [R]`` with the gradients ``grads``
        (each ``[R, ...]``, the slice's shape); ``rates`` scales a parameter's learning rate
        (MixFS3's ``a_rate`` for ``A``)."""
        rates = rates or {}
        on = active.to(grads[self.names[0]].dtype)  # [R]
        if self.kind is Optimizer.adam:
            steps = self.model._optim_steps.view(-1)
            t = steps.take(pairs) + active.long()  # [R]: the slice's own count
            steps.scatter_(0, pairs, t)
        for name in self.names:
            g = grads[name]
            shape = (-1, *[1] * (g.dim() - 1))
            lr = self.lr * rates.get(name, 1.0)
            if self.kind is Optimizer.sgd:
                # -(lr active) g: with lr = alpha, the plain autograd rule (one SGD step of alpha)
                increment = -(lr * on).view(shape) * g
            elif self.kind is Optimizer.rmsprop:
                v_all = self._flat(self._buffer("v", name))
                v = v_all.index_select(0, pairs)
                v_new = v * self.rms_decay + (1 - self.rms_decay) * g * g
                v_all.index_copy_(0, pairs, torch.where(active.view(shape), v_new, v))
                increment = -(lr * on).view(shape) * g / (v_new.sqrt() + self.eps)
            else:
                b1, b2 = self.betas
                m_all, v_all = (self._flat(self._buffer(s, name)) for s in ("m", "v"))
                m, v = m_all.index_select(0, pairs), v_all.index_select(0, pairs)
                m_new = m * b1 + (1 - b1) * g
                v_new = v * b2 + (1 - b2) * g * g
                m_all.index_copy_(0, pairs, torch.where(active.view(shape), m_new, m))
                v_all.index_copy_(0, pairs, torch.where(active.view(shape), v_new, v))
                tf = t.clamp(min=1).to(g.dtype)
                bias1 = 1 - torch.pow(b1, tf)  # [R]
                bias2_sqrt = (1 - torch.pow(b2, tf)).sqrt()
                denom = v_new.sqrt() / bias2_sqrt.view(shape) + self.eps
                increment = -(lr * on / bias1).view(shape) * m_new / denom
            self._flat(name).index_add_(0, pairs, increment)


def torch_optimizer(kind: Optimizer | str, params: list[torch.Tensor], lr: float,
                    betas: Sequence[float] = (0.9, 0.999), eps: float = 1e-8,
                    rms_decay: float = 0.99) -> torch.optim.Optimizer:
    """torch.optim's own optimizer with the same settings (what ``SliceOptimizer`` follows on
    one slice; the tests hold the two equal)."""
    kind = Optimizer(kind)
    if kind is Optimizer.sgd:
        return torch.optim.SGD(params, lr=lr)
    if kind is Optimizer.adam:
        return torch.optim.Adam(params, lr=lr, betas=tuple(betas), eps=eps)
    return torch.optim.RMSprop(params, lr=lr, alpha=rms_decay, eps=eps)

