"""The MixFS dynamics model: a feature-space model composed with a state-space one (section 3)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields

import torch

from mixfs_torch.choices import Optimizer, UpdateRule
from mixfs_torch.features import NGnet
from mixfs_torch.kernels.twins import has_twin
from mixfs_torch.models.base import (
    DynamicsModel,
    Errors,
    Transition,
    gather_actions,
    learned,
    matvec,
    pair_index,
)
from mixfs_torch.models.optim import SliceOptimizer
from mixfs_torch.rules import check_args


@has_twin
class MixFS(DynamicsModel):
    """``f_a(phi, x) = dF_a phi + phi(x + W_a phi + d_a)`` (eqs. 10-11).

    Parameters, all zero at the start: ``dF [R, A, K, K]``, ``W [R, A, D, K]``, ``d [R, A, D]``.

    Args:
        features: the basis ``phi``, also used inside the model (eq. 10).
        n_actions: ``|A|``.
        alpha: step size.
        update_rule: ``two_step`` (Alg. 2, the paper's) or ``autograd``, which takes one SGD step
            of size ``alpha`` on ``0.5 |phi' - f_a(phi, x)|^2 + lambda_x 0.5 |x' - x~'|^2`` over
            ``dF_a, W_a, d_a`` with the gradient through ``phi``. Both give the same ``dF_a``
            step; they differ in what ``W_a, d_a`` learn from.
        lambda_x: weight of the state-error term of the autograd loss (0: the feature loss only).
        constrain: apply section 3.3.2 to the transition matrix (the paper does).
        optimizer: the autograd rule's step, torch.optim's ``sgd``, ``adam`` or ``rmsprop``
            applied to the taken action's slice of each run, its state kept per slice
            (``models.optim``); ``sgd`` with ``lr = alpha`` is the plain autograd step. The
            two-step rule is Alg. 2 and has no optimizer.
        lr, betas, eps, rms_decay: the optimizer's settings (``lr`` defaults to ``alpha``).

    The state-space part (``_next_state``, what its parameters learn from the state error,
    ``_state_steps``, and the transition matrix's points, ``_points``) is all that MixFS3 changes.
    """

    dF: torch.Tensor
    W: torch.Tensor
    d: torch.Tensor
    name = "mixfs"
    #: the learned tensors, each ``[R, A, ...]``; updates read and write the action's slice
    _params: tuple[str, ...] = ("dF", "W", "d")

    def __init__(self, features: NGnet, n_actions: int, alpha: float,
                 update_rule: UpdateRule | str = UpdateRule.two_step, lambda_x: float = 0.0,
                 constrain: bool = True, optimizer: Optimizer | str = Optimizer.sgd,
                 lr: float | None = None, betas: Sequence[float] = (0.9, 0.999),
                 eps: float = 1e-8, rms_decay: float = 0.99) -> None:
        from mixfs_torch.schema import MixFSConfig  # the rule of every argument

        lr = alpha if lr is None else lr
        check_args(MixFSConfig, alpha=alpha, update_rule=update_rule, lambda_x=lambda_x,
                   optimizer=optimizer, lr=lr, betas=list(betas), eps=eps, rms_decay=rms_decay)
        super().__init__(features, n_actions, alpha, constrain)
        self.update_rule = UpdateRule(update_rule)
        self.lambda_x = float(lambda_x)
        r, k, dim = features.centres.shape
        opts = {"dtype": features.centres.dtype, "device": features.centres.device}
        self.dF = learned(torch.zeros(r, n_actions, k, k, **opts))
        self.W = learned(torch.zeros(r, n_actions, dim, k, **opts))
        self.d = learned(torch.zeros(r, n_actions, dim, **opts))
        for name, tensor in self._extra_parameters(r, n_actions, dim, opts).items():
            setattr(self, name, learned(tensor))
        self.optimizer = SliceOptimizer(self, self._params, optimizer, lr, betas, eps, rms_decay) \
            if self.update_rule is UpdateRule.autograd else None
        # the fused learn's rows of F^T (Kernels.dyna_learn computes a changed pair's rows as
        # its pops read them): which are computed, and the unit of each row's largest
        # log-density when it was last computed (a hint for the bounds: any unit is valid)
        self.register_buffer("_rows_ok", torch.zeros(r, n_actions, k, dtype=torch.bool,
                                                     device=opts["device"]), persistent=False)
        self.register_buffer("_guess", torch.arange(k, device=opts["device"]).expand(
            r, n_actions, k).contiguous(), persistent=False)
        self._bounds: tuple[torch.Tensor, torch.Tensor] | None = None

    def _extra_parameters(self, runs: int, n_actions: int, dim: int,
                          opts: dict) -> dict[str, torch.Tensor]:
        """Learned tensors beyond ``dF, W, d`` (MixFS3's ``A``), zero at the start."""
        return {}

    # --- the state-space part ----------------------------------------------------------------

    def _next_state(self, x: torch.Tensor, phi: torch.Tensor,
                    p: dict[str, torch.Tensor]) -> torch.Tensor:
        """Eq. (11), ``x~' = x + W_a phi + d_a``, with the action's parameters ``p``."""
        return x + matvec(p["W"], phi) + p["d"]

    def _state_steps(self, error: torch.Tensor, tr: Transition) -> dict[str, torch.Tensor]:
        """Alg. 2 lines 3-4: ``W_a += alpha e phi^T``, ``d_a += alpha e`` (``error = alpha e``,
        0 where a run waits)."""
        return {"W": error.unsqueeze(-1) * tr.phi.unsqueeze(-2), "d": error}

    def _points(self, mu: torch.Tensor, p: dict[str, torch.Tensor]) -> torch.Tensor:
        """Eq. (11) at ``phi = e_i``, ``x = mu_i`` for all ``i`` at once: ``mu [B, K(i), D]`` ->
        ``mu_i + W_a[:, i] + d_a``, ``[B, K(i), D]``."""
        return mu + p["W"].transpose(-1, -2) + p["d"].unsqueeze(-2)

    def _rate(self, name: str) -> float:
        """The step of ``name`` relative to ``alpha`` (MixFS3's ``A`` learns slower)."""
        return 1.0

    # --- the model ---------------------------------------------------------------------------

    def _gathered(self, action: torch.Tensor | int, batch_ndim: int) -> dict[str, torch.Tensor]:
        return {n: gather_actions(getattr(self, n), action, batch_ndim) for n in self._params}

    def predict_state(self, phi: torch.Tensor, x: torch.Tensor,
                      action: torch.Tensor | int) -> torch.Tensor:
        """The state-space part: ``x~' = x + W_a phi + d_a`` (eq. 11), ``[R, ..., D]``."""
        return self._next_state(x, phi, self._gathered(action, phi.dim() - 2))

    def predict(self, phi: torch.Tensor, x: torch.Tensor,
                action: torch.Tensor | int) -> torch.Tensor:
        p = self._gathered(action, phi.dim() - 2)
        return matvec(p["dF"], phi) + self.features(self._next_state(x, phi, p))

    @torch.no_grad()
    def update(self, transition: Transition) -> Errors:
        tr = transition
        if self.kernels is not None and self.update_rule is UpdateRule.two_step:
            feature_sq, state = self.kernels.mixfs_update(
                self.dF, self.W, self.d, getattr(self, "A", None), getattr(self, "a_rate", 0.0),
                self.features.coefficients, tr.x, tr.phi, tr.action, tr.x_next, tr.phi_next,
                tr.active, self.alpha, self._stale)
            return Errors(feature_sq, state)
        pairs = pair_index(tr.action, self.n_actions)
        flat = {n: getattr(self, n).view(-1, *getattr(self, n).shape[2:]) for n in self._params}
        p = {n: t.index_select(0, pairs) for n, t in flat.items()}
        # [R, 1]: alpha, 0 for the runs that wait
        step = self.alpha * tr.active.unsqueeze(-1).to(p["dF"].dtype)
        if self.update_rule is UpdateRule.two_step:
            # Alg. 2: both errors come from the predictions made before the update
            x_pred = self._next_state(tr.x, tr.phi, p)  # line 1
            phi_pred = matvec(p["dF"], tr.phi) + self.features(x_pred)  # line 2
            residual, state_residual = tr.phi_next - phi_pred, tr.x_next - x_pred
            state_error = state_residual * step
            feature_error = residual * step
            for name, increment in self._state_steps(state_error, tr).items():  # lines 3-4
                flat[name].index_add_(0, pairs, increment)
            flat["dF"].index_add_(0, pairs,
                                  feature_error.unsqueeze(-1) * tr.phi.unsqueeze(-2))  # line 5
            squared = residual.square().sum(-1)
        else:
            grads, squared = self.loss_gradient(tr, p)
            state_residual = tr.x_next - self._next_state(tr.x, tr.phi, p)
            self.optimizer.step(pairs, grads, tr.active,
                                {n: self._rate(n) for n in self._params if self._rate(n) != 1.0})
        self._mark_changed(pairs, tr.active)
        return Errors(squared * tr.active, state_residual.norm(dim=-1) * tr.active)

    def loss(self, tr: Transition, p: dict[str, torch.Tensor]
             ) -> tuple[torch.Tensor, torch.Tensor]:
        """The autograd rule's loss per run, ``[R]``, at the action's parameters ``p``
        (``dF [R, K, K]``, ``W [R, D, K]``, ``d [R, D]``, ...), and the squared feature error
        ``|phi' - f_a(phi, x)|^2`` it is made of, ``[R]``."""
        x_pred = self._next_state(tr.x, tr.phi, p)
        phi_pred = matvec(p["dF"], tr.phi) + self.features(x_pred)
        squared = (tr.phi_next - phi_pred).square().sum(-1)
        loss = 0.5 * squared
        if self.lambda_x:
            loss = loss + self.lambda_x * 0.5 * (tr.x_next - x_pred).square().sum(-1)
        return loss, squared

    def loss_gradient(self, tr: Transition, p: dict[str, torch.Tensor]
                      ) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """``d loss / d p`` per run by torch.autograd (each run's loss depends only on its own
        parameters, so the gradient of the sum is the per-run gradient), and the squared
        feature error before the step."""
        with torch.inference_mode(False), torch.enable_grad():
            # copies: tensors made in inference mode (the navigation loop's) cannot enter a graph
            leaves = {n: t.clone().requires_grad_(True) for n, t in p.items()}
            tr = Transition(**{f.name: getattr(tr, f.name).clone() for f in fields(tr)})
            loss, squared = self.loss(tr, leaves)
            grads = torch.autograd.grad(loss.sum(), list(leaves.values()))
        return dict(zip(leaves, grads, strict=True)), squared.detach()

    def compiled_state(self) -> dict:
        """What the fused learn (``Kernels.dyna_learn``) reads and writes of the model."""
        return {"kind": 1, "constrain": self.constrain, "alpha": self.alpha, "F": self.dF,
                "W": self.W, "d": self.d, "A": getattr(self, "A", None),
                "a_rate": getattr(self, "a_rate", 0.0), "coefficients": self.features.coefficients,
                "centres": self.features.centres, "stale": self._stale,
                "recomputed": self.recomputed, "matrix_t": self._matrix_t, "behind": self._behind,
                "rows": self._rows()}

    def _rows(self) -> tuple[torch.Tensor, ...]:
        """The fused learn's arrays for the rows it computes: ``_partial``, ``_rows_ok``,
        ``_guess`` and its scratch for the bounds, which it writes afresh whenever a pair
        changes (per point, its monomials ``[R, A, M, K]`` and the log-density of its guessed
        unit ``[R, A, K]``; not a buffer: nothing but the kernel reads it)."""
        r, a, k, _ = self.dF.shape
        m = self.W.shape[2] ** 2 + self.W.shape[2] + 1
        if self._bounds is None or self._bounds[1].dtype != self.dF.dtype \
                or self._bounds[1].device != self.dF.device:
            self._bounds = (self.dF.new_zeros(r, a, m, k), self.dF.new_zeros(r, a, k))
        return self._partial, self._rows_ok, self._guess, *self._bounds

    def _refresh_compiled(self, count: bool = True) -> None:
        if count:
            stale, recomputed, partial = self._stale, self.recomputed, self._partial
        else:  # the partial pairs' rows alone: a stale pair waits for its whole refresh
            stale, recomputed = torch.zeros_like(self._stale), torch.zeros_like(self.recomputed)
            partial = self._partial & ~self._stale
        self.kernels.mixfs_refresh(self.dF, self.W, self.d, getattr(self, "A", None),
                                   self.features.centres, self.features.coefficients,
                                   stale, recomputed, self.constrain, self._matrix_t,
                                   self._behind, partial, self._rows_ok)

    def _transition_columns(self, runs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Eq. (9) with eqs. (10-11) at ``phi = e_i``, ``x = mu_i``, all ``i`` of a pair at once::

            F_a[j, i] = f_a(e_i, mu_i)[j] = dF_a[j, i] + phi(mu_i + W_a[:, i] + d_a)[j]

        ``pairs [B] = runs A + actions``; the action's state parameters ``p`` (``W [B, D, K(i)]``,
        ``d [B, D]``); ``points[b, i, :] = mu_i + W_a[:, i] + d_a``, ``[B, K(i), D]``
        (``_points``); ``phi[b, i, j]`` the features of ``points[b, i]``, ``[B, K(i), K(j)]``;
        the result is ``[B, K(j), K(i)]``: ``dF_a`` plus ``phi`` transposed.
        """
        pairs = runs * self.n_actions + actions
        p = {n: getattr(self, n).view(-1, *getattr(self, n).shape[2:]).index_select(0, pairs)
             for n in self._params if n != "dF"}
        points = self._points(self.features.centres.index_select(0, runs), p)  # [B, K(i), D]
        phi = self.features(points, runs=runs)  # [B, K(i), K(j)]
        k = self.n_units
        return self.dF.view(-1, k, k).index_select(0, pairs).add_(phi.transpose(-1, -2))


@has_twin
class MixFS3(MixFS):
    """MixFS with a linear state term (the authors' later ``MMixFS3DynamicsModel``):
    ``f_a(phi, x) = dF_a phi + phi(x + A_a x + W_a phi + d_a)``.

    The one difference from MixFS is the state-space part: ``A [R, A, D, D]``, zero at the
    start, in the prediction ``x~' = x + A_a x + W_a phi + d_a``, learned from the same state error
    at ``a_rate * alpha`` (two-step: ``A_a += a_rate alpha e x^T``; autograd: its step scaled by
    ``a_rate``), and in the transition matrix's points ``mu_i + A_a mu_i + W_a[:, i] + d_a``.
    With ``a_rate = 0`` it is MixFS, bit for bit.
    """

    A: torch.Tensor
    name = "mixfs3"
    _params = ("dF", "W", "d", "A")

    def __init__(self, features: NGnet, n_actions: int, alpha: float,
                 update_rule: UpdateRule | str = UpdateRule.two_step, lambda_x: float = 0.0,
                 constrain: bool = True, a_rate: float = 0.1, **optimizer) -> None:
        from mixfs_torch.schema import MixFS3Config

        check_args(MixFS3Config, a_rate=a_rate)
        self.a_rate = float(a_rate)
        super().__init__(features, n_actions, alpha, update_rule, lambda_x, constrain,
                         **optimizer)

    def _extra_parameters(self, runs: int, n_actions: int, dim: int,
                          opts: dict) -> dict[str, torch.Tensor]:
        return {"A": torch.zeros(runs, n_actions, dim, dim, **opts)}

    def _next_state(self, x: torch.Tensor, phi: torch.Tensor,
                    p: dict[str, torch.Tensor]) -> torch.Tensor:
        return x + matvec(p["A"], x) + matvec(p["W"], phi) + p["d"]

    def _state_steps(self, error: torch.Tensor, tr: Transition) -> dict[str, torch.Tensor]:
        steps = super()._state_steps(error, tr)
        steps["A"] = self.a_rate * error.unsqueeze(-1) * tr.x.unsqueeze(-2)  # a_rate alpha e x^T
        return steps

    def _points(self, mu: torch.Tensor, p: dict[str, torch.Tensor]) -> torch.Tensor:
        return (mu + matvec(p["A"].unsqueeze(-3), mu) + p["W"].transpose(-1, -2)
                + p["d"].unsqueeze(-2))

    def _rate(self, name: str) -> float:
        return self.a_rate if name == "A" else 1.0
