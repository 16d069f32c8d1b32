"""The paper's claims, asserted on the package's own learners, in the smallest form that still
decides them. Each size was chosen from the AUCs of ten seeds (0-9) of the paper's jobs (25
runs x 300 episodes of each agent, map ``wall``): the first ``R`` runs and ``E`` episodes of each
seed are what a job of that size gives, and the size below is the smallest at which the claim
held at every one of the ten seeds; the smallest margin seen is said beside it. The intervals
are 95% percentile-bootstrap intervals of the mean over runs, computed here (``interval``).

- Fig. 4, section 5.2: Dyna-MG(MixFS)'s AUC above Dyna-MG(Simple)'s above Q(0)'s, the intervals
  apart. MixFS against Simple is decided by 6 runs x 100 episodes (a gap of at least 0.18
  between the intervals); Simple against Q(0) needs 25 runs x 250 episodes (a gap of at least
  0.03; Simple learns no faster than Q(0) over the first 100 episodes, where no number of runs
  up to 50 separates them, and at 25 runs x 200 the gap falls to 0.007).
- Fig. 5, section 5.3: with reward sources MixFS's AUC is higher than without, paired over runs
  (same seed, same run: the same basis and random streams): 5 runs x 30 episodes give every
  run's difference above 0 and the paired interval above 0.28.
- Fig. 2, section 4: MixFS's RMS below Simple's at every N_smp1 = 10, 20, .., 2000: even one
  run decides it (in every run of the ten seeds' 100, MixFS's worst run was below Simple's best
  at every N, by at least 0.035).

The quick pass runs the cheap halves; the slow test runs all of Fig. 4 and 5's claims together
at 25 x 250 (the paper's 25 x 300 with ``pytest --full``).
"""

from __future__ import annotations

import helpers
import numpy as np
import pytest

from mixfs_torch.experiments.accuracy import train as train_accuracy
from mixfs_torch.experiments.control import train

AGENTS = {"Q(0)": "agent=q0", "Simple": "agent=dyna_simple", "MixFS": "agent=dyna_mixfs"}


def interval(values: np.ndarray, n_boot: int = 10_000) -> tuple[float, float]:
    """The 95% percentile-bootstrap interval of the mean of ``values`` over its first axis."""
    values = np.asarray(values, dtype=float)
    rng = np.random.default_rng(12345)
    means = values[rng.integers(0, len(values), (n_boot, len(values)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5], axis=0)
    return lo, hi


def auc(agent: str, runs: int, episodes: int, sources: bool = False) -> np.ndarray:
    """Each run's AUC (its mean return over its episodes) in the paper's maze, ``[runs]``."""
    cfg = helpers.compose("navigate", AGENTS[agent], "env.map=wall",
                          f"reward_sources={str(sources).lower()}", runs=runs,
                          episodes=episodes, tensorboard=False)
    metrics = train(cfg)
    returns = np.array(metrics["returns"])
    assert returns.shape == (runs, episodes)
    assert metrics["auc_mean"] == pytest.approx(returns.mean(), abs=1e-12)
    return returns.mean(axis=1)


def assert_above(high: np.ndarray, low: np.ndarray, what: str) -> None:
    (lo, _), (_, hi) = interval(high), interval(low)
    assert lo > hi, f"{what}: {high.mean():.4f} [{lo:.4f}, ...] against {low.mean():.4f} " \
                    f"[..., {hi:.4f}]"


def assert_paired_gain(with_: np.ndarray, without: np.ndarray) -> None:
    difference = with_ - without
    lo, _ = interval(difference)
    assert lo > 0, (difference, lo)
    assert (difference > 0).all(), difference


# --- the quick halves --------------------------------------------------------------------------

@pytest.mark.quick
def test_mixfs_learns_faster_than_simple_in_the_maze():
    """Fig. 4's first claim at 6 runs x 100 episodes."""
    assert_above(auc("MixFS", 6, 100), auc("Simple", 6, 100), "MixFS over Simple")


@pytest.mark.quick
def test_reward_sources_make_mixfs_learn_faster():
    """Fig. 5 against Fig. 4 for MixFS, paired over 5 runs x 30 episodes."""
    assert_paired_gain(auc("MixFS", 5, 30, sources=True), auc("MixFS", 5, 30))


def fig2_rms(model: str, runs: int) -> np.ndarray:
    cfg = helpers.compose("accuracy", f"model={model}", runs=runs,
                          n_samples=list(range(10, 2001, 10)), tensorboard=False)
    rms = np.array(train_accuracy(cfg)["rms_runs"])
    assert rms.shape == (runs, 200)
    return rms


@pytest.mark.quick
def test_mixfs_is_more_accurate_than_simple_at_every_n(full):
    """Fig. 2 at every one of its 200 N_smp1: 3 runs (the paper's 10 with --full), the mean
    below and the intervals apart at each."""
    runs = 10 if full else 3
    simple, mixfs = fig2_rms("simple", runs), fig2_rms("mixfs", runs)
    assert (mixfs.mean(0) < simple.mean(0)).all()
    (_, mixfs_hi), (simple_lo, _) = interval(mixfs), interval(simple)
    apart = mixfs_hi < simple_lo
    assert apart.all(), np.arange(10, 2001, 10)[~apart]


# --- all of Figs. 4 and 5 -------------------------------------------------------------------

@pytest.mark.slow
def test_the_papers_control_claims(full):
    """MixFS over Simple over Q(0), the intervals apart, and MixFS with reward sources over
    MixFS without, paired: 25 runs x 250 episodes (the paper's 300 with --full)."""
    runs, episodes = (25, 300) if full else (25, 250)
    aucs = {agent: auc(agent, runs, episodes) for agent in AGENTS}
    assert_above(aucs["MixFS"], aucs["Simple"], "MixFS over Simple")
    assert_above(aucs["Simple"], aucs["Q(0)"], "Simple over Q(0)")
    with_sources = auc("MixFS", runs, episodes, sources=True)
    lo, _ = interval(with_sources - aucs["MixFS"])
    assert lo > 0, (with_sources.mean(), aucs["MixFS"].mean(), lo)
