"""The same program on a GPU: tiny jobs on ``device=cuda`` agree with the CPU (skipped without
a CUDA device)."""

from __future__ import annotations

import helpers
import numpy as np
import pytest
import torch

from mixfs_torch.experiments import accuracy, control

pytestmark = [pytest.mark.gpu,
              pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")]


@pytest.mark.parametrize("model", ["simple", "mixfs", "mixfs_autograd"])
def test_accuracy_on_cuda_matches_the_cpu(model):
    small = [f"model={model}", "runs=3", "n_samples=[10,50,200]", "tensorboard=false"]
    cpu = accuracy.train(helpers.compose("accuracy", *small, "device=cpu"))
    gpu = accuracy.train(helpers.compose("accuracy", *small, "device=cuda"))
    np.testing.assert_allclose(gpu["rms_runs"], cpu["rms_runs"], rtol=1e-9)


@pytest.mark.parametrize("agent", ["q0", "dyna_simple", "dyna_mixfs"])
def test_navigation_on_cuda_runs_and_matches_the_first_episodes(agent):
    small = [f"agent={agent}", "runs=3", "episodes=3", "tensorboard=false"]
    cpu = control.train(helpers.compose("navigate", *small, "device=cpu"))
    gpu = control.train(helpers.compose("navigate", *small, "device=cuda"))
    # the same streams and float64 arithmetic: the first episodes agree closely (later ones
    # may part where a Boltzmann draw lands within rounding of a boundary)
    np.testing.assert_allclose(np.array(gpu["returns"])[:, 0], np.array(cpu["returns"])[:, 0],
                               atol=1e-9)
    assert gpu["agent"] == cpu["agent"]
