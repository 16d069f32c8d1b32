"""The fused learn computes a MixFS transition matrix's rows only as its pops read them.

``Kernels.dyna_learn`` marks a changed (run, action) pair partial and bounds each entry
``F_a[i, j]`` the pop needs before it computes row ``j`` of ``F^T``: the planner must then make
every decision the whole matrix makes, so these tests hold it to the part-by-part compiled path
(each part the same C arithmetic, the matrix refreshed whole) bit for bit, and to backup counts
worked out from the whole matrix, with ``th2`` placed exactly on an entry.
"""

from __future__ import annotations

import copy
import math

import pytest
import torch
from helpers import compose, rollout

from mixfs_torch.agent.agent import DynaAgent
from mixfs_torch.models.base import Transition

# every test here is in the quick tier (make check), and of the compiled path: skipped where no
# C compiler builds the kernels
pytestmark = [pytest.mark.quick, pytest.mark.usefixtures("compiled_kernels")]


class PartByPart(DynaAgent):
    """The same agent, each part compiled, but ``learn`` part by part: the model's matrix is
    refreshed whole whenever the planner asks for it."""

    def fused(self) -> bool:
        return False


def part_by_part(agent: DynaAgent) -> DynaAgent:
    twin = copy.deepcopy(agent)
    twin.__class__ = PartByPart
    return twin


def job(agent: str = "dyna_mixfs", *extra: str, runs: int = 3):
    return rollout(compose("navigate", f"agent={agent}", "env.features.n_per_axis=6", *extra,
                           runs=runs, episodes=40, tensorboard=False))


def tensors(agent: DynaAgent) -> dict[str, torch.Tensor]:
    agent.model.transition_matrix()  # the partial pairs completed, F made current
    return {n: t for n, t in [*agent.named_parameters(), *agent.named_buffers()]
            if n not in ("model._rows_ok", "model._guess")}  # the fused learn's own records


def transitions(ro, steps: int) -> list[Transition]:
    """The first ``steps`` transitions of ``ro``'s job, as its learner saw them (cloned)."""
    seen, learn = [], ro.agent.learn

    def keep(tr: Transition) -> torch.Tensor:
        seen.append(Transition(**{k: v.clone() for k, v in vars(tr).items()}))
        return learn(tr)

    ro.agent.learn = keep  # a replaced learn: this job's learner steps part by part
    for _ in range(steps):
        ro.step()
    return seen


@pytest.mark.parametrize("agent, extra", [("dyna_mixfs", []),
                                          ("dyna_mixfs", ["model.constrain=false"]),
                                          ("dyna_mixfs3", [])])
def test_the_fused_learn_leaves_every_tensor_as_the_whole_matrix_would_bit_for_bit(agent, extra):
    """A job's first 300 transitions into two fresh learners: Q, the reward model, the model,
    the queue, the backup counts and the completed matrices, equal to the bit."""
    sequence = transitions(job(agent, *extra), 300)
    fused = job(agent, *extra).agent
    twin = part_by_part(fused)
    assert fused.fused() and not twin.fused()
    with torch.inference_mode():
        for tr in sequence:
            copied = Transition(**{k: v.clone() for k, v in vars(tr).items()})
            assert torch.equal(fused.learn(tr), twin.learn(copied))
    assert int(fused.planner.updates.sum()) > 0
    assert bool(fused.model._partial.any())  # the fused learn did leave rows out
    mine, theirs = tensors(fused), tensors(twin)
    assert mine.keys() == theirs.keys()
    for name in mine:
        assert torch.equal(mine[name], theirs[name]), name


def one_pop(ro, th2: float, i: int) -> tuple[DynaAgent, torch.Tensor]:
    """A learner after one fused learn whose transition changes nothing and queues nothing
    (its features are zero, its next state the model's own prediction), with only feature
    ``i`` queued, one pop and ``th2``; and the backups it made per run."""
    agent = copy.deepcopy(ro.agent)
    model, planner = agent.model, agent.planner
    runs, dim = model.d.shape[0], model.d.shape[2]
    x = torch.zeros(runs, dim, dtype=torch.float64)
    action = torch.zeros(runs, dtype=torch.long)
    tr = Transition(x=x, phi=torch.zeros(runs, model.n_units, dtype=torch.float64),
                    action=action, reward=torch.zeros(runs, dtype=torch.float64),
                    x_next=x + model.d[:, 0], phi_next=torch.zeros(runs, model.n_units,
                                                                     dtype=torch.float64),
                    active=torch.ones(runs, dtype=torch.bool))
    model.forget_cache()  # every pair changed: each is marked partial, every row bounded
    planner.queue.zero_()
    planner.queue[:, i] = 1.0
    planner.n_plan, planner.th2 = 1, th2
    before = planner.updates.clone()
    with torch.inference_mode():
        agent.learn(tr)
    return agent, planner.updates - before


#: the grid's own widths, and units so narrow (0.02 of the spacing) that a column's features
#: are one-hot: there the bound of the entry is the entry itself, to its margin
WIDTHS = {"default": [], "one-hot": ["env.features.std_scale=0.02", "env.features.noise=0"],
          "one-hot-unconstrained": ["env.features.std_scale=0.02", "env.features.noise=0",
                                     "model.constrain=false"]}


@pytest.mark.parametrize("width", WIDTHS)
def test_an_entry_exactly_on_th2_is_no_predecessor_and_just_above_it_is(width):
    """th2 set to run 0's largest entry ``max_a F_a[i, j]`` over ``j != i`` of the popped
    feature ``i``: that predecessor is left out, as ``F > th2`` says; one ulp lower it is
    backed up. Each count is the number of entries above th2 in the whole matrix, and each
    learner equals the part-by-part one to the bit."""
    ro = job("dyna_mixfs", *WIDTHS[width], runs=2)
    with torch.inference_mode():
        for _ in range(150):
            ro.step()
    F = ro.agent.model.transition_matrix().clone()  # [R, A, K(j), K(i)]: F_a[j, i]
    i = int(ro.agent.q.theta[0].abs().sum(0).argmax())  # a well-learned feature
    row = F[:, :, i, :].amax(dim=1)  # [R, K(j)]: max_a F_a[i, j]
    row[:, i] = -math.inf
    top = float(row[0].max())
    assert top > 0.05, "the case needs a predecessor"
    for th2 in (top, math.nextafter(top, -math.inf)):
        fused, backups = one_pop(ro, th2, i)
        expected = (row > th2).sum(dim=1)
        assert torch.equal(backups, expected), th2
        twin = part_by_part(ro.agent)
        reference, reference_backups = one_pop_part_by_part(ro, twin, th2, i)
        assert torch.equal(backups, reference_backups)
        assert torch.equal(fused.q.theta, reference.q.theta)
        assert torch.equal(fused.planner.queue, reference.planner.queue)
    assert int((row[0] > top).sum()) + 1 == int((row[0] > math.nextafter(top, -math.inf)).sum())


def one_pop_part_by_part(ro, twin: DynaAgent, th2: float, i: int):
    holder = copy.copy(ro)
    holder.agent = twin
    return one_pop(holder, th2, i)


def test_a_partial_matrix_is_completed_before_anything_else_reads_it():
    """After fused steps, ``transition_matrix`` and the matrix error see whole matrices: the
    same as a refresh from the parameters, and nothing counted for the completion."""
    ro = job()
    with torch.inference_mode():
        for _ in range(60):
            ro.step()
    model = ro.agent.model
    assert bool(model._partial.any()) and not bool(model._rows_ok.all())
    counts = model.recomputed.clone()
    Ft = model.transition_matrix(transposed=True).clone()
    assert not bool(model._partial.any())
    assert torch.equal(model.recomputed, counts)
    model.forget_cache()
    assert torch.equal(model.transition_matrix(transposed=True), Ft)
