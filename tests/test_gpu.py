"""The same program on a GPU: tiny jobs on ``device=cuda`` agree with the CPU (skipped without
a CUDA device)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from mixfs_torch.experiments import accuracy, navigation

pytestmark = [pytest.mark.gpu,
              pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")]


def _cfg(conf_dir: str, name: str, *overrides: str):
    with initialize_config_dir(config_dir=conf_dir, version_base="1.3"):
        return compose(name, overrides=["tensorboard=false", *overrides])


@pytest.mark.parametrize("model", ["simple", "mixfs", "mixfs_autograd"])
def test_accuracy_on_cuda_matches_the_cpu(conf_dir, model):
    small = [f"model={model}", "runs=3", "n_samples=[10,50,200]"]
    cpu = accuracy.train(_cfg(conf_dir, "accuracy", *small, "device=cpu"))
    gpu = accuracy.train(_cfg(conf_dir, "accuracy", *small, "device=cuda"))
    np.testing.assert_allclose(gpu["rms_runs"], cpu["rms_runs"], rtol=1e-9)


@pytest.mark.parametrize("agent", ["q0", "dyna_simple", "dyna_mixfs"])
def test_navigation_on_cuda_runs_and_matches_the_first_episodes(conf_dir, agent):
    small = [f"agent={agent}", "runs=3", "episodes=3"]
    cpu = navigation.train(_cfg(conf_dir, "navigate", *small, "device=cpu"))
    gpu = navigation.train(_cfg(conf_dir, "navigate", *small, "device=cuda"))
    # the same streams and float64 arithmetic: the first episodes agree closely (later ones
    # may part where a Boltzmann draw lands within rounding of a boundary)
    np.testing.assert_allclose(np.array(gpu["returns"])[:, 0], np.array(cpu["returns"])[:, 0],
                               atol=1e-9)
