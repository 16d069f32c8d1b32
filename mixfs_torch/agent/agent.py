"""One real step of linear Dyna-MG for every run: act, learn Q, learn the models, plan (Alg. 1)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from mixfs_torch.agent.dyna_mg import DynaMG
from mixfs_torch.agent.q import LinearQ
from mixfs_torch.identity import code_fields, no_code
from mixfs_torch.kernels.twins import has_twin, unchanged
from mixfs_torch.models.base import DynamicsModel, Transition
from mixfs_torch.models.reward import RewardModel


@has_twin
class DynaAgent(nn.Module):
    """Q(0) plus, where a planner is given, the dynamics and reward models and MG sweeping.

    Without a planner (or with ``n_plan = 0``) this is Q(0)-learning; its models would never be
    read, so none are learned.
    """

    def __init__(self, q: LinearQ, model: DynamicsModel | None = None,
                 reward: RewardModel | None = None, planner: DynaMG | None = None) -> None:
        super().__init__()
        if planner is not None and (model is None or reward is None):
            raise ValueError("a planner needs a dynamics model and a reward model")
        self.q, self.model, self.reward, self.planner = q, model, reward, planner
        runs, like = q.theta.shape[0], {"dtype": q.theta.dtype, "device": q.theta.device}
        # the model's errors on the real transitions, summed per run: since the logs last read
        # them (feature_rms; not in checkpoints), and over the job (model_errors; in checkpoints,
        # so that a resumed job reports what an uninterrupted one does)
        for name, persistent in (("_feature_sq", False), ("_feature_steps", False),
                                 ("_job_feature_sq", True), ("_job_state", True),
                                 ("_job_steps", True)):
            self.register_buffer(name, torch.zeros(runs, **like), persistent=persistent)
        self.kernels = None  # the compiled learn, where every part has kernels (fused())

    @property
    def plans(self) -> bool:
        return self.planner is not None and self.planner.n_plan > 0

    def feature_rms(self) -> torch.Tensor | None:
        """The model's one-step feature-prediction error on the real transitions since the last
        call, per run (Fig. 2's RMS: over steps and feature components), ``[R]`` (NaN for a run
        without a step); None without a model. Starts the next window."""
        if not self.plans:
            return None
        rms = (self._feature_sq / (self._feature_steps * self.model.n_units)).sqrt()
        self._feature_sq.zero_()
        self._feature_steps.zero_()
        return rms

    def model_errors(self) -> dict[str, torch.Tensor | None] | None:
        """The model's errors on all of the job's real transitions, per run ``[R]``:
        ``feature_rms`` (Fig. 2's RMS) and ``state_error``, the mean ``|x' - x~'|`` of a model
        with a state part (None for Simple). None without a model."""
        if not self.plans:
            return None
        steps = self._job_steps
        feature = (self._job_feature_sq / (steps * self.model.n_units)).sqrt()
        state = self._job_state / steps if hasattr(self.model, "predict_state") else None
        return {"feature_rms": feature, "state_error": state}

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # checkpoints made before the job's model errors were kept have none: start them at 0
        for name in ("_job_feature_sq", "_job_state", "_job_steps"):
            state_dict.setdefault(prefix + name, getattr(self, name).clone())
        # the feature mass: counted from the resume on where the checkpoint has none, and
        # taken (counted or not from now on) where it has one
        mass = prefix + "_feature_mass_rows"
        if "_feature_mass_rows" in self._buffers:
            state_dict.setdefault(mass, torch.zeros_like(self._feature_mass_rows))
        elif mass in state_dict:
            self.register_buffer("_feature_mass_rows", torch.zeros_like(state_dict[mass]))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def identity(self) -> dict[str, str | bool | None]:
        """What the agent is, as ``metrics.json``'s ``agent`` says it: the planner
        (``"none"`` for Q(0)), the model and its update rule (None without one), whether the
        reward model starts from reward sources, and the code of the planner and of the model
        (``planner_class``, ``planner_source``, ``planner_file``, ``model_class``, ...:
        ``mixfs_torch.identity``; all None for Q(0), which has neither)."""
        if not self.plans:
            return {"planner": "none", "model": None, "update_rule": None,
                    "reward_sources": False, **no_code("planner"), **no_code("model")}
        model = self.model.identity()
        return {"planner": self.planner.name, "model": model.pop("model"),
                "update_rule": model.pop("update_rule", None),
                "reward_sources": self.reward.has_sources,
                **code_fields("planner", type(self.planner)), **model}

    #: where ``act`` finds the runs that step now (``count_feature_mass``); None: no counting
    _stepping: Callable[[], torch.Tensor] | None = None

    def act(self, phi: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Every run's action ``[R]`` (``LinearQ.act``); with ``count_feature_mass`` on, the
        step's ``phi`` also goes into the feature mass of the action taken, where a run steps."""
        action = self.q.act(phi, u)
        if self._stepping is not None:
            # row r A + a_n of the mass, or the spare last row for a run that does not step
            rows = torch.where(self._stepping(), self._mass_offsets + action, self._spare_row)
            self._feature_mass_rows.index_add_(0, rows, phi)
        return action

    def count_feature_mass(self, stepping: Callable[[], torch.Tensor]) -> None:
        """From now on, sum each real step's ``phi(x_n)`` into ``feature_mass [R, A, K]`` at its
        run and action ``a_n``, for the runs ``stepping()`` gives (``[R]`` bool: the rollout's
        ``active``, which ``act`` is called with, in ``Rollout.step``).

        The sum is kept beside the learner, not in it: one ``index_add_`` per step that nothing
        the learner computes reads (about 12 us a batched step of 25 runs), in checkpoints (so
        a resumed job goes on with it) and cloned by the numerical guard with the rest. It
        weighs the planner's matrix error (``models.matrix_error``). Counting where ``act`` is
        called keeps the learn step, which one compiled call may be (``fused``), as it is.
        """
        theta = self.q.theta
        runs, n_actions, k = theta.shape
        if "_feature_mass_rows" not in self._buffers:
            # [R A + 1, K]: row r A + a of (run r, action a), and a spare row that takes the
            # steps of the runs that wait (cheaper than masking phi)
            self.register_buffer("_feature_mass_rows", theta.new_zeros(runs * n_actions + 1, k))
        self._mass_offsets = torch.arange(0, runs * n_actions, n_actions, device=theta.device)
        self._spare_row = torch.tensor(runs * n_actions, device=theta.device)
        self._stepping = stepping

    def __getstate__(self) -> dict:
        # a copy (deepcopy, pickle) keeps the mass but not where the runs that step come from
        # (the rollout's, which the copy does not have): it counts again once told
        # (count_feature_mass)
        state = self.__dict__.copy()
        state.pop("_stepping", None)
        return state

    @property
    def feature_mass(self) -> torch.Tensor | None:
        """``[R, A, K]``: ``sum_n phi_i(x_n)`` over each run's real steps that took action
        ``a`` since the job started (``count_feature_mass``), a view of the agent's sum; None
        where nothing is counted."""
        rows = self._buffers.get("_feature_mass_rows")
        if rows is None:
            return None
        runs, n_actions, k = self.q.theta.shape
        return rows[:-1].view(runs, n_actions, k)

    def learn(self, tr: Transition) -> torch.Tensor:
        """Alg. 1 lines 9-24 on one transition per run; returns the TD error ``[R]``.

        ``tr.phi_next`` is the learning target: zero where the episode terminated.
        """
        if self.fused():
            return self._learn_fused(tr)
        delta = self.q.update(tr.phi, tr.action, tr.reward, tr.phi_next, tr.active)
        if self.plans:
            errors = self.model.update(tr)
            # add_, not +=: a module's += sets the attribute again, through nn.Module's slow path
            self._feature_sq.add_(errors.feature_sq)
            self._feature_steps.add_(tr.active)
            self._job_feature_sq.add_(errors.feature_sq)
            self._job_steps.add_(tr.active)
            if errors.state is not None:
                self._job_state.add_(errors.state)
            self.reward.update(tr)
            self.planner.put_features(tr.phi, delta, tr.active)
            self.planner.plan(self.q.theta, self.model.transition_matrix, self.reward.b,
                              tr.active)
        return delta

    def fused(self) -> bool:
        """Whether ``learn`` is one compiled call (``Kernels.dyna_learn``): the agent, Q, the
        reward model, the dynamics model and Dyna-MG's planner all step compiled, each being
        exactly the code its twin was written against (``mixfs_torch.kernels.twins``: a
        subclass that overrides a method, a replaced method or a setting the twin does not
        honour, such as the autograd rule, sends its part, and so the learn, to torch).
        Otherwise each part is called in turn, on its own path."""
        if self.kernels is None or not self.plans:
            return False
        q, model, reward, planner = self.q, self.model, self.reward, self.planner
        return (q.kernels is not None and reward.kernels is not None
                and model.kernels is not None and planner.kernels is not None
                and isinstance(planner, DynaMG)
                # the methods the one call skips, still as they were (no class patched since)
                and unchanged(self, "learn") and unchanged(q, "update")
                and unchanged(reward, "update") and unchanged(model, "update")
                and unchanged(planner, "put_features", "plan"))

    def _learn_fused(self, tr: Transition) -> torch.Tensor:
        """``learn`` as ``mixfs_torch.kernels``' ``dyna_learn``: the same parts in the same
        order, with no Python between them."""
        q, model, reward, planner = self.q, self.model, self.reward, self.planner
        return self.kernels.dyna_learn(
            tr, q=(q.theta, q.alpha, q.gamma), reward=(reward.b, reward.alpha),
            model=model.compiled_state(),
            planner=(planner.queue, planner.updates, planner.n_plan, planner.th1, planner.th2,
                     planner.gamma, planner.alpha),
            sums=(self._feature_sq, self._feature_steps, self._job_feature_sq, self._job_steps,
                  self._job_state))

