"""The dynamics-model interface the planner sees, and the one transition type every learner uses."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch
from torch import nn

from mixfs_torch.features import NGnet
from mixfs_torch.identity import code_fields
from mixfs_torch.rules import check_args


@dataclass
class Transition:
    """One real transition per run, all runs at once.

    Attributes:
        x: ``[R, D]`` state ``x_n``.
        phi: ``[R, K]`` features ``phi(x_n)``.
        action: ``[R]`` (long) action ``a_n``.
        reward: ``[R]`` reward ``R_n``.
        x_next: ``[R, D]`` the real next state ``x_{n+1}`` (also where the episode terminated).
        phi_next: ``[R, K]`` the learning target ``phi(x_{n+1})``; zero where the episode
            terminated, as in linear Dyna.
        active: ``[R]`` (bool) the runs that made this transition; the others stay unchanged.
    """

    x: torch.Tensor
    phi: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    x_next: torch.Tensor
    phi_next: torch.Tensor
    active: torch.Tensor


@dataclass
class Errors:
    """A model's errors on one transition per run, of the prediction made before its step
    (``[R]`` each, 0 where a run waits): what the logs and ``metrics.json`` report of it.

    Attributes:
        feature_sq: ``|phi' - f_a(phi, x)|^2``, summed over the feature components.
        state: ``|x' - x~'|`` of a model with a state-space part (MixFS), else None.
    """

    feature_sq: torch.Tensor
    state: torch.Tensor | None = None


def gather_actions(param: torch.Tensor, action: torch.Tensor | int,
                   batch_ndim: int = 0) -> torch.Tensor:
    """``param [R, A, *S]`` at ``action [R, ...]`` -> ``[R, ..., *S]``.

    An int action is the same for every run and state: the result is ``[R, 1, ..., 1, *S]``
    with ``batch_ndim`` ones, which broadcasts against a batch of states.
    """
    if isinstance(action, int):
        p = param[:, action]
        return p.view(p.shape[0], *([1] * batch_ndim), *p.shape[1:])
    runs = torch.arange(param.shape[0], device=param.device)
    return param[runs.view(-1, *([1] * (action.dim() - 1))), action]


def pair_index(action: torch.Tensor, n_actions: int) -> torch.Tensor:
    """``action [R]`` -> ``r * A + action[r]``, each run's row in a per-action parameter viewed
    as ``[R * A, ...]``. Updates read and write their slices through it with ``index_select``
    and ``index_add_``, which on a CPU cost a fraction of advanced indexing."""
    runs = action.shape[0]
    return torch.arange(0, runs * n_actions, n_actions, device=action.device) + action


def learned(tensor: torch.Tensor) -> nn.Parameter:
    """A learned tensor of a model, as an ``nn.Parameter``: in ``parameters()``, in the state
    dict under its name, open to ``torch.func.functional_call`` and gradient hooks.

    The models learn by their own rules, in place and without autograd (Alg. 1 and 2; the
    autograd rule takes its gradient on copies), so a parameter starts without
    ``requires_grad``; ``model.requires_grad_()`` turns it on for gradients of one's own.
    """
    return nn.Parameter(tensor, requires_grad=False)


def matvec(matrix: torch.Tensor, vector: torch.Tensor) -> torch.Tensor:
    """``[..., M, N] @ [..., N] -> [..., M]``, broadcasting the leading dimensions."""
    return (matrix @ vector.unsqueeze(-1)).squeeze(-1)


def constrain_columns(F: torch.Tensor, inplace: bool = False) -> torch.Tensor:
    """The constraint of section 3.3.2 on ``F [..., K(j), K(i)]``.

    Every entry is clipped to ``[0, 1]``; a column ``i`` (the successor distribution of feature
    ``i``) whose sum exceeds 1 is divided by its sum. ``inplace=True`` overwrites ``F``.
    """
    F = F.clamp_(0.0, 1.0) if inplace else F.clamp(0.0, 1.0)
    total = F.sum(dim=-2, keepdim=True).clamp_(min=1.0)
    return F.div_(total)


class DynamicsModel(nn.Module, ABC):
    """A learned model of the next feature vector, ``phi' ~ f_a(phi(x), x)``, for every run.

    Subclasses keep their learned tensors as parameters (``learned``) with the run and action
    dimensions first (``[R, A, ...]``) and implement ``predict`` (which is ``forward``:
    ``model(phi, x, action)``), ``update`` and ``_transition_columns``. The
    feature transition matrix (eq. 9) is computed lazily per (run, action), as in section 3.3.1:
    only when asked for, and only where the parameters changed since the last computation;
    ``recomputed [R, A]`` counts the computations.

    Args:
        features: the run's basis, ``phi``.
        n_actions: ``|A|``.
        alpha: step size of the on-line updates.
        constrain: apply the constraint of section 3.3.2 to the transition matrix.
    """

    recomputed: torch.Tensor
    #: what the model is, as ``metrics.json``'s ``agent.model`` names it
    name: str = "model"

    def __init__(self, features: NGnet, n_actions: int, alpha: float, constrain: bool) -> None:
        from mixfs_torch.schema import SimpleConfig

        if n_actions < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}")
        check_args(SimpleConfig, alpha=alpha)  # every model's step size keeps one rule
        super().__init__()
        self.features = features
        self.n_actions = n_actions
        self.alpha = float(alpha)
        self.constrain = bool(constrain)
        r, k, _ = features.centres.shape
        opts = {"dtype": features.centres.dtype, "device": features.centres.device}
        # derived from the parameters: not in checkpoints, and recomputed after loading one
        if self._keeps_matrix:
            self.register_buffer("_matrix", torch.zeros(r, n_actions, k, k, **opts),
                                 persistent=False)
        self.register_buffer("_matrix_t", torch.zeros(r, n_actions, k, k, **opts),
                             persistent=False)
        # the pairs whose ``_matrix_t`` a compiled refresh wrote and ``_matrix`` does not yet
        # follow: the planner reads only F^T, so F is transposed from it when asked for
        self.register_buffer("_behind", torch.zeros(r, n_actions, dtype=torch.bool,
                                                    device=opts["device"]), persistent=False)
        # the pairs whose ``_matrix_t`` holds only the rows a compiled planner read (the fused
        # learn computes a MixFS matrix's rows as its pops read them): completed when asked for
        self.register_buffer("_partial", torch.zeros(r, n_actions, dtype=torch.bool,
                                                     device=opts["device"]), persistent=False)
        self.register_buffer("_stale", torch.ones(r, n_actions, dtype=torch.bool,
                                                  device=opts["device"]))
        self.register_load_state_dict_post_hook(DynamicsModel._all_stale)
        self.register_buffer("recomputed", torch.zeros(r, n_actions, dtype=torch.long,
                                                       device=opts["device"]))
        self.kernels = None  # compiled twins of update and the refresh (mixfs_torch.kernels)

    def identity(self) -> dict[str, str | None]:
        """What the model is: ``{"model": name, "update_rule": ...}`` (None where it has none)
        and its code, ``model_class``, ``model_source`` and ``model_file``
        (``mixfs_torch.identity.code_fields``; a subclass that overrides this keeps them)."""
        rule = getattr(self, "update_rule", None)
        return {"model": self.name, "update_rule": None if rule is None else str(rule.value),
                **code_fields("model", type(self))}

    @property
    def runs(self) -> int:
        return self.features.runs

    @property
    def n_units(self) -> int:
        return self.features.n_units

    def forward(self, phi: torch.Tensor, x: torch.Tensor,
                action: torch.Tensor | int) -> torch.Tensor:
        """``predict``: the predicted next feature vector."""
        return self.predict(phi, x, action)

    @abstractmethod
    def predict(self, phi: torch.Tensor, x: torch.Tensor,
                action: torch.Tensor | int) -> torch.Tensor:
        """The predicted next feature vector: ``phi [R, ..., K]``, ``x [R, ..., D]``,
        ``action [R, ...]`` or an int -> ``[R, ..., K]``."""

    @abstractmethod
    def update(self, transition: Transition) -> Errors:
        """One on-line step on ``transition`` for every active run; returns the errors of the
        prediction made before the step (``Errors``), which the logs turn into
        ``model/feature_rms`` and ``metrics.json`` into ``model_errors``."""

    @abstractmethod
    def _transition_columns(self, runs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Eq. (9) before any constraint, for the pairs ``(runs[b], actions[b])``: ``[B, K, K]``
        with ``[b, j, i] = f_a(e_i, mu_i)[j]``, a tensor of its own (the constraint overwrites
        it)."""

    def _mark_changed(self, pairs: torch.Tensor, active: torch.Tensor) -> None:
        """The pairs ``pairs [R]`` (from ``pair_index``) changed where ``active [R]``."""
        stale = self._stale.view(-1)
        stale.scatter_(0, pairs, stale.take(pairs) | active)

    @staticmethod
    def _all_stale(module: DynamicsModel, _incompatible_keys) -> None:
        module.forget_cache()  # the cache is not in the state: recompute it when asked

    def forget_cache(self) -> None:
        """Treat every cached transition matrix as stale (after writing parameters directly)."""
        self._stale.fill_(True)

    #: whether the transition matrix needs a cache of its own (not when it is a parameter)
    _keeps_matrix = True

    def _where(self, stale: torch.Tensor, action: int | None) -> tuple[torch.Tensor, ...]:
        """``runs, actions, pairs`` of the true entries of ``stale`` (``[R, A]``, or the
        ``[R, 1]`` column of ``action``), ``pairs`` as ``pair_index`` gives them."""
        runs, actions = stale.nonzero(as_tuple=True)
        if action is not None:
            actions = torch.full_like(actions, action)
        return runs, actions, runs * self.n_actions + actions

    @torch.no_grad()
    def _refresh(self, stale: torch.Tensor, action: int | None) -> None:
        """Recompute the cache where ``stale`` (``[R, A]``, or ``[R, 1]`` for ``action``)."""
        runs, actions, pairs = self._where(stale, action)
        F = self._transition_columns(runs, actions)
        if self.constrain:
            F = constrain_columns(F, inplace=True)  # F is the model's own fresh result
        k = self.n_units
        if self._keeps_matrix:
            self._matrix.view(-1, k, k).index_copy_(0, pairs, F)
        self._matrix_t.view(-1, k, k).index_copy_(0, pairs, F.transpose(-1, -2))
        self._partial.view(-1).index_fill_(0, pairs, False)

    @torch.no_grad()
    def complete_cache(self) -> None:
        """Compute the rows of ``_matrix_t`` that a compiled planner left out (the pairs
        ``_partial`` and not stale), with nothing counted: afterwards every pair not stale
        holds its whole matrix. The compiled path computes them with the kernels' arithmetic,
        the torch path with torch's."""
        todo = self._partial & ~self._stale
        if not bool(todo.any()):
            return
        if self.kernels is not None:
            self._refresh_compiled(count=False)
        else:
            self._refresh(todo, None)
        self._partial &= self._stale  # a stale pair's rows wait for its whole refresh

    def _refresh_compiled(self, count: bool = True) -> None:
        """``_refresh`` of every stale pair by the model's kernel, which also counts them in
        ``recomputed`` and marks them fresh, and of the partial pairs' missing rows;
        ``count=False``: the partial pairs' rows alone."""
        raise NotImplementedError(f"{type(self).__name__} has no compiled refresh")

    def _current_matrix(self) -> torch.Tensor:
        return self._matrix

    def transition_matrix(self, action: int | None = None, transposed: bool = False,
                          lazy: bool = False) -> torch.Tensor | None:
        """Feature transition matrices: ``F [R, K, K]`` for one action, ``[R, A, K, K]`` for all.

        ``F[r, j, i]`` estimates the probability of going from feature ``i`` to feature ``j``.
        ``transposed=True`` gives ``F^T`` laid out contiguously (row ``i`` is the successor
        distribution of feature ``i``), which the planner reads row by row. The result is the
        model's cache (or, for a model whose matrix is a parameter, that parameter), not a copy:
        read it, keep it only until the next update. ``lazy=True``: None instead of ``F`` where
        ``F`` would first have to be transposed from ``F^T`` (after a compiled refresh, which
        writes ``F^T`` alone); a planner that can read ``F^T`` instead asks so.
        """
        if action is not None and not 0 <= action < self.n_actions:
            raise IndexError(f"action must be in [0, {self.n_actions}), got {action}")
        stale = self._stale if action is None else self._stale[:, action:action + 1]
        if action is None and self.kernels is not None:
            self._refresh_compiled()  # every stale pair, counted and marked fresh
        else:
            if bool(stale.any()):
                self._refresh(stale, action)
                counts = (self.recomputed if action is None
                          else self.recomputed[:, action:action + 1])
                counts += stale
                stale.zero_()
            self.complete_cache()
        if not transposed and self._keeps_matrix and bool(self._behind.any()):
            if lazy:
                return None
            self._catch_up()
        matrix = self._matrix_t if transposed else self._current_matrix()
        return matrix if action is None else matrix[:, action]

    @torch.no_grad()
    def _catch_up(self) -> None:
        """``_matrix`` of the pairs ``_behind`` transposed from ``_matrix_t``."""
        k, pairs = self.n_units, self._behind.view(-1).nonzero().squeeze(1)
        self._matrix.view(-1, k, k).index_copy_(
            0, pairs, self._matrix_t.view(-1, k, k).index_select(0, pairs).transpose(-1, -2))
        self._behind.zero_()
