"""The example of a task of one's own (``protocol_example.py``, this folder): it is a batched
task, a short job learns it, it resumes bit for bit, and ``docs/own-task.md`` shows its code."""

from __future__ import annotations

import re

import helpers
import numpy as np
import protocol_example
import pytest
import torch

from mixfs_torch.envs import BatchedTask
from mixfs_torch.experiments.control import rollout_from_config, train
from mixfs_torch.logging import load_checkpoint, save_checkpoint

EXAMPLE = helpers.ROOT / "tests" / "protocol_example.py"
PAGE = helpers.ROOT / "docs" / "own-task.md"
BEGIN, END = "<!-- protocol example -->", "<!-- /protocol example -->"


def config(runs: int = 4, episodes: int = 30):
    return helpers.compose("control", runs=runs, episodes=episodes, tensorboard=False)


@pytest.mark.quick
def test_the_corridor_keeps_the_protocol():
    task = protocol_example.Corridor(3)
    assert isinstance(task, BatchedTask)
    assert task.reset().tolist() == [[0.0]] * 3
    action, active = torch.tensor([1, 0, 1]), torch.tensor([True, True, False])
    x, reward, terminated, truncated = task.step(action, active)
    assert x.tolist() == [[1.0], [0.0], [0.0]]  # the inactive run stays
    assert reward.tolist() == [0.0] * 3 and not terminated.any() and not truncated.any()
    task.x[0] = 8.0
    x, reward, terminated, _ = task.step(action, torch.ones(3, dtype=torch.bool))
    assert reward.tolist() == [1.0, 0.0, 0.0] and terminated.tolist() == [True, False, False]
    assert task.reset(terminated).tolist() == [[0.0], [0.0], [1.0]]


@pytest.mark.quick
def test_a_short_job_learns_to_walk_to_the_end(tmp_path):
    metrics = train(config(), tmp_path / "job", builder=protocol_example.build)
    assert metrics["task"] == {"env": "corridor", "max_steps": 40}
    returns, lengths = np.array(metrics["returns"]), np.array(metrics["lengths"])
    terminated = np.array(metrics["terminated"])
    assert (terminated == (returns == 1.0)).all()
    # most last episodes reach the end, and in fewer steps than the first ones took
    assert terminated[:, -10:].mean() >= 0.8, terminated
    assert lengths[:, -10:].mean() < lengths[:, :5].mean()
    assert (tmp_path / "job" / "metrics.json").is_file()


def test_a_rollout_of_the_example_resumes_bit_for_bit(tmp_path):
    cfg = config(runs=2, episodes=6)
    device, dtype = helpers.CPU, helpers.F64

    def fresh():
        return rollout_from_config(cfg, device, dtype, builder=protocol_example.build)

    whole = fresh()
    for _ in range(60):
        whole.step()
    save_checkpoint(tmp_path / "checkpoint.pt", {"rollout": whole.state_dict()})
    again = fresh()
    again.load_state_dict(load_checkpoint(tmp_path / "checkpoint.pt")["rollout"])
    for run in (whole, again):
        while not run.finished:
            run.step()
    assert again.steps == whole.steps
    assert torch.equal(again.returns, whole.returns) and torch.equal(again.lengths, whole.lengths)
    assert torch.equal(again.agent.q.theta, whole.agent.q.theta)


def readme_example() -> str | None:
    """The code between the page's markers, without its fence; None without the markers."""
    text = PAGE.read_text()
    found = re.search(re.escape(BEGIN) + r"(.*?)" + re.escape(END), text, flags=re.S)
    if found is None:
        return None
    block = found.group(1).strip()
    block = re.sub(r"^```[a-z]*\n", "", block)
    return re.sub(r"\n```$", "", block).strip()


def test_the_readme_shows_the_example_as_it_is():
    shown = readme_example()
    assert shown is not None, f"{PAGE.name} has no protocol example between {BEGIN} and {END}"
    assert shown == EXAMPLE.read_text().strip()
