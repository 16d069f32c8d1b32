"""What a learner holds in memory, counted by hand, and a job that would not fit refused
before it starts, naming the sizes."""

from __future__ import annotations

import helpers
import pytest

from mixfs_torch import memory
from mixfs_torch.config import ConfigError
from mixfs_torch.experiments.control import train


def model_cfg(agent: str, *overrides: str):
    cfg = helpers.compose("control", f"agent={agent}", *overrides)
    return cfg.model if cfg.planner.get("_target_") else None


@pytest.mark.parametrize("agent, overrides, matrices", [
    # F, F^T; the guard's copy of F (a checkpoint streams F into its file, copying nothing)
    ("dyna_simple", (), 1 + 1 + 1),
    # with the constraint Simple keeps the constrained F as well
    ("dyna_simple", ("model.constrain=true",), 1 + 2 + 1),
    # dF, F and F^T; one copy of dF in the guard
    ("dyna_mixfs", (), 1 + 2 + 1),
    ("dyna_mixfs3", (), 1 + 2 + 1),
    # Adam's two moments of dF; the guard copies them with dF (3), and the last checkpoint,
    # written while the job ends, copies them (2: buffers, not parameters)
    ("dyna_mixfs_autograd", ("optimizer=adam",), 1 + 2 + 2 + 3 + 2),
    ("dyna_mixfs_autograd", ("optimizer=sgd",), 1 + 2 + 0 + 1 + 0),
    ("q0", (), 0),
])
def test_the_matrices_of_a_run_counted_by_hand(agent, overrides, matrices):
    need = memory.footprint(model_cfg(agent, *overrides), n_units=10, n_actions=2)
    assert sum(need.matrices.values()) == matrices
    assert need.per_matrix == 10 * 10 * 8
    assert need.per_run == 2 * matrices * 800 and need.total(3) == 3 * need.per_run
    assert memory.footprint(model_cfg(agent, *overrides), 10, 2, itemsize=4).per_run == \
        need.per_run // 2


@pytest.mark.quick
def test_a_job_that_does_not_fit_is_refused_with_its_sizes():
    need = memory.footprint(model_cfg("dyna_mixfs"), n_units=10, n_actions=2)  # 6400 B a run
    room = memory.OVERHEAD + 3 * 6400 + 5
    assert memory.refusal_words(need, 3, room) is None
    words = memory.refusal_words(need, 4, room)
    assert words.startswith("the job needs about 512 MiB and 512 MiB is available: 4 runs "
                            "x 6.2 KiB per run (2 actions x 4 matrices of 10 x 10 float64")
    assert "at most 3 runs fit (runs=3)" in words
    assert "not even one run fits" in memory.refusal_words(need, 1, memory.OVERHEAD + 6399)


@pytest.mark.quick
def test_the_memory_available_is_read_from_meminfo_and_the_cgroup(tmp_path):
    info = tmp_path / "meminfo"
    info.write_text("MemTotal:       32000000 kB\nMemAvailable:   20000000 kB\n")
    assert memory._meminfo(info) == 20000000 * 1024
    assert memory._meminfo(tmp_path / "none") is None
    v2 = tmp_path / "v2"
    v2.mkdir()
    (v2 / "memory.max").write_text("max\n")
    assert memory._cgroup_room(v2) is None  # no limit
    (v2 / "memory.max").write_text("1000000\n")
    (v2 / "memory.current").write_text("400000\n")
    assert memory._cgroup_room(v2) == 600000
    v1 = tmp_path / "v1"
    (v1 / "memory").mkdir(parents=True)
    (v1 / "memory" / "memory.limit_in_bytes").write_text("3000\n")
    (v1 / "memory" / "memory.usage_in_bytes").write_text("1000\n")
    assert memory._cgroup_room(v1) == 2000
    assert memory._cgroup_room(tmp_path / "none") is None
    assert memory.available() is None or memory.available() > 0


def test_train_refuses_runs_that_would_not_fit_before_any_work(tmp_path, monkeypatch):
    # the maze at 32 x 32 = 1024 units, 4 actions, MixFS: 4 x 4 x 1024^2 x 8 B = 128 MiB a run;
    # in 1 GiB with 512 MiB for the rest, 4 runs fit
    monkeypatch.setattr(memory, "available", lambda device="cpu": 2**30)
    cfg = helpers.compose("navigate", "env.features.n_per_axis=32", runs=25, episodes=1,
                          tensorboard=False)
    with pytest.raises(ConfigError) as refused:
        train(cfg, tmp_path / "job")
    line = str(refused.value)
    assert line.startswith("config key 'runs' = 25 is not allowed: the job needs about 3.6 GiB "
                           "and 1.0 GiB is available: 25 runs x 128 MiB per run (4 actions x 4 "
                           "matrices of 1024 x 1024 float64 (8.0 MiB each")
    assert "at most 4 runs fit (runs=4)" in line
    assert not (tmp_path / "job" / "metrics.json").exists()
