"""The MixFS dynamics model: a feature-space model composed with a state-space one (section 3)."""

from __future__ import annotations

from dataclasses import fields

import torch

from mixfs_torch.choices import UpdateRule
from mixfs_torch.features import NGnet
from mixfs_torch.models.base import DynamicsModel, Transition, gather_actions, matvec, pair_index
from mixfs_torch.rules import check_args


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
    """

    dF: torch.Tensor
    W: torch.Tensor
    d: torch.Tensor

    def __init__(self, features: NGnet, n_actions: int, alpha: float,
                 update_rule: UpdateRule | str = UpdateRule.two_step, lambda_x: float = 0.0,
                 constrain: bool = True) -> None:
        from mixfs_torch.schema import MixFSConfig  # the rule of every argument

        check_args(MixFSConfig, alpha=alpha, update_rule=update_rule, lambda_x=lambda_x)
        super().__init__(features, n_actions, alpha, constrain)
        self.update_rule = UpdateRule(update_rule)
        self.lambda_x = float(lambda_x)
        r, k, dim = features.centres.shape
        opts = {"dtype": features.centres.dtype, "device": features.centres.device}
        self.register_buffer("dF", torch.zeros(r, n_actions, k, k, **opts))
        self.register_buffer("W", torch.zeros(r, n_actions, dim, k, **opts))
        self.register_buffer("d", torch.zeros(r, n_actions, dim, **opts))

    name = "mixfs"

    def predict_state(self, phi: torch.Tensor, x: torch.Tensor,
                      action: torch.Tensor | int) -> torch.Tensor:
        """The state-space part: ``x~' = x + W_a phi + d_a`` (eq. 11), ``[R, ..., D]``."""
        nb = phi.dim() - 2
        return (x + matvec(gather_actions(self.W, action, nb), phi)
                + gather_actions(self.d, action, nb))

    def predict(self, phi: torch.Tensor, x: torch.Tensor,
                action: torch.Tensor | int) -> torch.Tensor:
        x_pred = self.predict_state(phi, x, action)
        return matvec(gather_actions(self.dF, action, phi.dim() - 2), phi) + self.features(x_pred)

    def update(self, transition: Transition) -> None:
        tr = transition
        pairs = pair_index(tr.action, self.n_actions)
        k, dim = self.n_units, self.features.state_dim
        dF_all, W_all, d_all = self.dF.view(-1, k, k), self.W.view(-1, dim, k), self.d.view(-1, dim)
        dF, W, d = (p.index_select(0, pairs) for p in (dF_all, W_all, d_all))
        step = self.alpha * tr.active.unsqueeze(-1).to(dF.dtype)  # [R, 1]: 0 for the runs that wait
        if self.update_rule is UpdateRule.two_step:
            # Alg. 2: both errors come from the predictions made before the update
            x_pred = tr.x + matvec(W, tr.phi) + d  # line 1
            phi_pred = matvec(dF, tr.phi) + self.features(x_pred)  # line 2
            state_error = (tr.x_next - x_pred) * step
            feature_error = (tr.phi_next - phi_pred) * step
            W_all.index_add_(0, pairs, state_error.unsqueeze(-1) * tr.phi.unsqueeze(-2))  # line 3
            d_all.index_add_(0, pairs, state_error)  # line 4
            dF_all.index_add_(0, pairs, feature_error.unsqueeze(-1) * tr.phi.unsqueeze(-2))  # 5
        else:
            grad_dF, grad_W, grad_d = self.loss_gradient(tr, dF, W, d)
            dF_all.index_add_(0, pairs, -step.unsqueeze(-1) * grad_dF)
            W_all.index_add_(0, pairs, -step.unsqueeze(-1) * grad_W)
            d_all.index_add_(0, pairs, -step * grad_d)
        self._mark_changed(pairs, tr.active)

    def loss(self, tr: Transition, dF: torch.Tensor, W: torch.Tensor,
             d: torch.Tensor) -> torch.Tensor:
        """The autograd rule's loss per run, ``[R]``, at the action's parameters
        ``dF [R, K, K]``, ``W [R, D, K]``, ``d [R, D]``."""
        x_pred = tr.x + matvec(W, tr.phi) + d
        phi_pred = matvec(dF, tr.phi) + self.features(x_pred)
        loss = 0.5 * (tr.phi_next - phi_pred).square().sum(-1)
        if self.lambda_x:
            loss = loss + self.lambda_x * 0.5 * (tr.x_next - x_pred).square().sum(-1)
        return loss

    def loss_gradient(self, tr: Transition, dF: torch.Tensor, W: torch.Tensor,
                      d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``d loss / d (dF, W, d)`` per run by torch.autograd (each run's loss depends only on its
        own parameters, so the gradient of the sum is the per-run gradient)."""
        with torch.inference_mode(False), torch.enable_grad():
            # copies: tensors made in inference mode (the navigation loop's) cannot enter a graph
            leaves = [p.clone().requires_grad_(True) for p in (dF, W, d)]
            tr = Transition(**{f.name: getattr(tr, f.name).clone() for f in fields(tr)})
            total = self.loss(tr, *leaves).sum()
            grads = torch.autograd.grad(total, leaves)
        return grads[0], grads[1], grads[2]

    def _transition_columns(self, runs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Eq. (9) with eqs. (10-11) at ``phi = e_i``, ``x = mu_i``, all ``i`` of a pair at once::

            F_a[j, i] = f_a(e_i, mu_i)[j] = dF_a[j, i] + phi(mu_i + W_a[:, i] + d_a)[j]

        ``pairs [B] = runs A + actions``; ``W [B, D, K(i)] = W_a``, ``d [B, D] = d_a``;
        ``points[b, i, :] = mu_i + W_a[:, i] + d_a``, ``[B, K(i), D]``; ``phi[b, i, j]`` the
        features of ``points[b, i]``, ``[B, K(i), K(j)]``; the result is ``[B, K(j), K(i)]``:
        ``dF_a`` plus ``phi`` transposed.
        """
        # column i of eq. (9): dF_a[:, i] + phi(mu_i + W_a[:, i] + d_a)
        pairs = runs * self.n_actions + actions
        k, dim = self.n_units, self.features.state_dim
        W = self.W.view(-1, dim, k).index_select(0, pairs)
        d = self.d.view(-1, dim).index_select(0, pairs)
        points = (self.features.centres.index_select(0, runs) + W.transpose(-1, -2)
                  + d.unsqueeze(-2))  # [B, K(i), D]
        phi = self.features(points, runs=runs)  # [B, K(i), K(j)]
        return self.dF.view(-1, k, k).index_select(0, pairs).add_(phi.transpose(-1, -2))
