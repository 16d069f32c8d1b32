"""Fig. 2's experiment (section 4): the 1-D system, the RMS, the config and the app."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import helpers
import numpy as np
import pytest
import torch
from hydra.errors import ConfigCompositionException, HydraException
from hydra.utils import instantiate

from mixfs_torch.config import ConfigError
from mixfs_torch.envs.line1d import Line1D
from mixfs_torch.experiments.accuracy import rms_error, train
from mixfs_torch.features import NGnet
from mixfs_torch.models import MixFS, MixFS3, SimpleDynamics, UpdateRule
from mixfs_torch.seeding import run_generators

F64 = torch.float64
MUS = [-2.0, -1.0, 0.0, 1.0, 2.0]
VAR = 1 / 9
GRID = [-2.5 + 0.02 * i for i in range(251)]


def f_hand(x: float) -> float:
    """Eq. (12)."""
    return max(min(1.2 * x + 0.5, 2.0), -1.0)


def phi_hand(x: float) -> list[float]:
    """Eq. (3) for the 5 units of section 4 (equal variances: the density factor cancels)."""
    g = [math.exp(-((x - m) ** 2) / (2 * VAR)) for m in MUS]
    return [gi / sum(g) for gi in g]


def phi_np(x: np.ndarray) -> np.ndarray:
    logp = -((np.asarray(x)[..., None] - np.array(MUS)) ** 2) / (2 * VAR)
    p = np.exp(logp - logp.max(-1, keepdims=True))
    return p / p.sum(-1, keepdims=True)


# --- the 1-D system ----------------------------------------------------------------------------

@pytest.mark.quick
@pytest.mark.parametrize("x, expected", [(-2.5, -1.0), (-1.25, -1.0), (-1.0, -0.7), (0.0, 0.5),
                                         (0.5, 1.1), (1.25, 2.0), (1.6, 2.0), (2.5, 2.0)])
def test_eq_12_by_hand(x, expected):
    system = Line1D()
    assert f_hand(x) == pytest.approx(expected, abs=1e-12)
    got = system.step(torch.tensor([[[x]]], dtype=F64))
    assert got.shape == (1, 1, 1)
    assert float(got) == pytest.approx(expected, abs=1e-12)


@pytest.mark.quick
def test_evaluation_grid():
    grid = Line1D().evaluation_grid()
    assert grid.shape == (251, 1) and grid.dtype == F64
    np.testing.assert_allclose(grid[:, 0].numpy(), GRID, rtol=0, atol=1e-12)
    assert float(grid[0]) == pytest.approx(-2.5, abs=1e-12)
    assert float(grid[-1]) == pytest.approx(2.5, abs=1e-12)


@pytest.mark.quick
def test_training_states_are_uniform_on_the_sample_range():
    system = Line1D()
    x = system.sample_states(run_generators(0, 2), 20_000)
    assert x.shape == (2, 20_000, 1) and x.dtype == F64
    assert float(x.min()) >= -2.5 and float(x.max()) <= 2.5
    # U(-2.5, 2.5): mean 0, standard deviation 5 / sqrt(12) (sampling error ~0.01)
    assert x.mean(dim=(1, 2)).abs().max() < 0.05
    np.testing.assert_allclose(x.std(dim=(1, 2)).numpy(), 5 / math.sqrt(12), rtol=0.02)
    assert not torch.equal(x[0], x[1])
    again = system.sample_states(run_generators(0, 2), 20_000)
    assert torch.equal(x, again)


# --- the RMS -----------------------------------------------------------------------------------

@pytest.mark.quick
def test_rms_of_untrained_models_by_hand():
    """An untrained Simple model predicts 0, an untrained MixFS predicts phi(x) (eq. 10 with
    dF = 0, W = 0, d = 0): their RMS over the grid is computed here point by point."""
    targets = [phi_hand(f_hand(x)) for x in GRID]
    rms_zero = math.sqrt(sum(t * t for row in targets for t in row) / (251 * 5))
    rms_identity = math.sqrt(sum((p - t) ** 2 for x, row in zip(GRID, targets, strict=True)
                                 for p, t in zip(phi_hand(x), row, strict=True)) / (251 * 5))
    system = Line1D()
    features = NGnet.from_centres([[m] for m in MUS], VAR, runs=2)
    grid = system.evaluation_grid().expand(2, -1, -1)
    grid_phi, target = features(grid), features(system.step(grid))
    simple = SimpleDynamics(features, 1, 0.1)
    mixfs = MixFS(features, 1, 0.1)
    np.testing.assert_allclose(rms_error(simple, grid, grid_phi, target).numpy(),
                               [rms_zero] * 2, rtol=1e-12)
    np.testing.assert_allclose(rms_error(mixfs, grid, grid_phi, target).numpy(),
                               [rms_identity] * 2, rtol=1e-12)


def reference_rms(kind: str, xs: np.ndarray, checkpoints: list[int], alpha: float = 0.1):
    """One run trained on the stream ``xs`` by the paper's rules (Alg. 1 line 13 or Alg. 2) in
    numpy, its RMS on the grid after each checkpoint."""
    grid = np.array(GRID)
    grid_phi, target = phi_np(grid), phi_np(np.clip(1.2 * grid + 0.5, -1, 2))
    F, dF, W, d = np.zeros((5, 5)), np.zeros((5, 5)), np.zeros(5), 0.0
    out = []
    for n, x in enumerate(xs, start=1):
        x_next = f_hand(x)
        phi, phi_next = phi_np(x), phi_np(x_next)
        if kind == "simple":
            F += alpha * np.outer(phi_next - F @ phi, phi)
        else:
            x_pred = x + W @ phi + d
            phi_pred = dF @ phi + phi_np(x_pred)
            W, d = W + alpha * (x_next - x_pred) * phi, d + alpha * (x_next - x_pred)
            dF = dF + alpha * np.outer(phi_next - phi_pred, phi)
        if n in checkpoints:
            if kind == "simple":
                pred = grid_phi @ F.T
            else:
                pred = grid_phi @ dF.T + phi_np(grid + grid_phi @ W + d)
            out.append(math.sqrt(np.mean((pred - target) ** 2)))
    return out


@pytest.fixture
def compose_cfg():
    """``compose_cfg(*overrides, **shrink)``: the real config, shrunk where the overrides do not
    set the key themselves."""
    def _compose(*overrides: str, runs=2, n_samples=(10, 20), tensorboard=False):
        return helpers.compose("accuracy", *overrides, runs=runs, n_samples=list(n_samples),
                               tensorboard=tensorboard)

    return _compose


@pytest.mark.quick
@pytest.mark.parametrize("model", ["simple", "mixfs"])
def test_train_rms_matches_a_hand_trained_model(compose_cfg, model):
    checkpoints = [1, 3, 10]
    cfg = compose_cfg(f"model={model}", "seed=5", "first_run=1", n_samples=checkpoints)
    metrics = train(cfg)
    xs = Line1D().sample_states(run_generators(5, 2, first_run=1), 10)[..., 0].numpy()
    expected = [reference_rms(model, xs[r], checkpoints) for r in range(2)]
    assert metrics["n_samples"] == checkpoints
    np.testing.assert_allclose(metrics["rms_runs"], expected, rtol=1e-9)


@pytest.mark.quick
def test_evaluating_a_stream_at_n_is_a_run_with_n_samples(compose_cfg):
    alone = train(compose_cfg(n_samples=[20]))
    among = train(compose_cfg(n_samples=[5, 20, 30]))
    np.testing.assert_allclose([row[1] for row in among["rms_runs"]],
                               [row[0] for row in alone["rms_runs"]], rtol=1e-13)


# --- the config --------------------------------------------------------------------------------

MODELS = {"simple": (SimpleDynamics, None), "mixfs": (MixFS, UpdateRule.two_step),
          "mixfs_autograd": (MixFS, UpdateRule.autograd), "mixfs3": (MixFS3, UpdateRule.two_step),
          "mixfs3_autograd": (MixFS3, UpdateRule.autograd)}
IDENTITY = {"simple": ("simple", None), "mixfs": ("mixfs", "two_step"),
            "mixfs_autograd": ("mixfs", "autograd"), "mixfs3": ("mixfs3", "two_step"),
            "mixfs3_autograd": ("mixfs3", "autograd")}  # metrics.json's model, update_rule


@pytest.mark.quick
def test_every_model_config_is_in_the_tables():
    names = sorted(p.stem for p in (helpers.ROOT / "conf" / "model").glob("*.yaml"))
    assert names == sorted(MODELS) == sorted(IDENTITY)


@pytest.mark.quick
def test_defaults_are_the_papers(compose_cfg):
    cfg = helpers.compose("accuracy")
    assert cfg.runs == 10 and cfg.alpha == 0.1 and cfg.dtype == "float64"
    assert list(cfg.n_samples) == list(range(10, 2001, 10))
    assert [c[0] for c in cfg.env.features.centres] == MUS
    assert cfg.env.features.sigma == pytest.approx(1 / 9, rel=1e-15)
    system = instantiate(cfg.env.system)
    for x in (-2.0, 0.3, 1.5):
        assert float(system.step(torch.tensor(x, dtype=F64))) == pytest.approx(f_hand(x))


@pytest.mark.parametrize("experiment", [None, "fig2"])
@pytest.mark.parametrize("model", list(MODELS))
def test_every_option_composes_instantiates_and_trains(compose_cfg, tmp_path, model,
                                                       experiment):
    overrides = [f"model={model}", "env=line1d"]
    if experiment is not None:
        overrides.append(f"experiment={experiment}")
    cfg = compose_cfg(*overrides, tensorboard=True)
    cls, rule = MODELS[model]
    built = instantiate(cfg.model, features=NGnet.from_centres([[0.0], [1.0]], 0.5),
                        n_actions=1)
    assert type(built) is cls and built.alpha == cfg.alpha
    if rule is not None:
        assert built.update_rule is rule
    assert isinstance(instantiate(cfg.env.system), Line1D)

    out = tmp_path / "job"
    returned = train(cfg, output_dir=out)
    metrics = json.loads((out / "metrics.json").read_text())
    assert {"model", "update_rule", "task", "n_samples", "rms_mean", "rms_runs",
            "config"} <= metrics.keys()
    # what the model is, from the fields alone
    assert (metrics["model"], metrics["update_rule"]) == IDENTITY[model]
    assert metrics["task"]["env"] == "line1d" and metrics["task"]["slope"] == 1.2
    assert metrics["n_samples"] == [10, 20]
    rms_runs = np.array(metrics["rms_runs"])
    assert rms_runs.shape == (2, 2) and np.all(np.isfinite(rms_runs)) and np.all(rms_runs > 0)
    np.testing.assert_allclose(metrics["rms_mean"], rms_runs.mean(axis=0), rtol=1e-12)
    assert metrics["config"]["runs"] == 2
    assert metrics["config"]["model"]["_target_"] == cfg.model._target_
    np.testing.assert_allclose(returned["rms_runs"], rms_runs, rtol=0)
    lo, hi = np.array(metrics["rms_ci95"])
    assert np.all(lo <= metrics["rms_mean"]) and np.all(np.array(metrics["rms_mean"]) <= hi)
    assert list(out.glob("events.out.tfevents.*"))


BAD = [("alpha=-1", "alpha"), ("alpha=0", "alpha"), ("runs=0", "runs"),
       ("n_samples=[]", "n_samples"), ("n_samples=[0,10]", "n_samples"),
       ("first_run=-1", "first_run"), ("dtype=float16", "dtype"), ("device=cuda:99", "device"),
       ("model.update_rule=sgd", "model.update_rule"), ("model.lambda_x=-1", "model.lambda_x"),
       ("env.features.sigma=0", "env.features.sigma"),
       ("env.features.centres=[]", "env.features.centres")]


@pytest.mark.parametrize("override, key", BAD)
def test_a_bad_value_fails_before_any_work_naming_the_key(compose_cfg, tmp_path, override, key):
    out = tmp_path / "job"
    # a wrong type or an unknown choice fails while composing (the schema), a value out of
    # range in train's validation: both before any work, both naming the key
    try:
        cfg = compose_cfg(override, tensorboard=True)
    except ConfigCompositionException as err:
        assert key in f"{err} {err.__cause__}"
    else:
        with pytest.raises(ConfigError, match=f"'{key}'"):
            train(cfg, output_dir=out)
    assert not (out / "metrics.json").exists()
    assert not out.exists()  # not even a TensorBoard file


@pytest.mark.quick
@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without a GPU")
def test_cuda_without_a_gpu_fails_before_any_work(compose_cfg, tmp_path):
    out = tmp_path / "job"
    with pytest.raises(ConfigError, match="'device'"):
        train(compose_cfg("device=cuda", tensorboard=True), output_dir=out)
    assert not out.exists()


@pytest.mark.quick
def test_a_negative_seed_is_refused_by_name_before_any_work(compose_cfg, tmp_path):
    # a seed is an integer >= 0 (the schema's rule); 0 is the smallest that trains
    out = tmp_path / "job"
    with pytest.raises(ConfigError, match=r"'seed' = -1 is not allowed: an integer >= 0"):
        train(compose_cfg("seed=-1"), output_dir=out)
    assert not out.exists()
    metrics = train(compose_cfg("seed=0"), output_dir=out)
    assert np.all(np.isfinite(metrics["rms_runs"])) and out.exists()


@pytest.mark.quick
def test_an_unknown_model_is_refused_by_hydra(compose_cfg):
    with pytest.raises(HydraException, match="model"):
        compose_cfg("model=foo")


@pytest.mark.parametrize("model", list(MODELS))
def test_float32_agrees_with_float64(compose_cfg, model):
    double = train(compose_cfg(f"model={model}", n_samples=[10, 200]))
    single = train(compose_cfg(f"model={model}", "dtype=float32", n_samples=[10, 200]))
    np.testing.assert_allclose(single["rms_runs"], double["rms_runs"], rtol=1e-5)


# --- determinism and the runs ------------------------------------------------------------------

@pytest.mark.parametrize("model", list(MODELS))
def test_same_seed_same_metrics(compose_cfg, model):
    a = train(compose_cfg(f"model={model}", "seed=3"))
    b = train(compose_cfg(f"model={model}", "seed=3"))
    assert a["rms_runs"] == b["rms_runs"] and a["rms_mean"] == b["rms_mean"]
    c = train(compose_cfg(f"model={model}", "seed=4"))
    assert c["rms_runs"] != a["rms_runs"]


@pytest.mark.parametrize("model", list(MODELS))
def test_a_batch_of_runs_equals_single_run_jobs(compose_cfg, model):
    batched = train(compose_cfg(f"model={model}", runs=3, n_samples=[10, 50]))
    for r in range(3):
        single = train(compose_cfg(f"model={model}", f"first_run={r}", runs=1,
                                   n_samples=[10, 50]))
        np.testing.assert_allclose(single["rms_runs"][0], batched["rms_runs"][r], rtol=1e-12)
    assert batched["rms_runs"][0] != batched["rms_runs"][1]


# --- the app -----------------------------------------------------------------------------------

def run_app(tmp_path: Path, *overrides: str) -> subprocess.CompletedProcess:
    return helpers.run_app("accuracy", tmp_path, *overrides, timeout=120)


def test_the_app_end_to_end(tmp_path):
    done = run_app(tmp_path, "runs=2", "n_samples=[10,20]")
    assert done.returncode == 0, done.stderr
    job = tmp_path / "job"
    metrics = json.loads((job / "metrics.json").read_text())
    assert metrics["n_samples"] == [10, 20] and np.array(metrics["rms_runs"]).shape == (2, 2)
    assert list(job.glob("events.out.tfevents.*"))
    assert (job / ".hydra" / "config.yaml").exists()
    # a start line and an end line, as the control app's jobs say them, and the summary
    assert (f"start: MixFS on line1d, 2 runs x 20 samples (the RMS at 2 values of N_smp1, 10 "
            f"to 20), overrides [runs=2 n_samples=[10,20]], in {job}") in done.stderr
    lo, hi = (side[-1] for side in metrics["rms_ci95"])
    assert (f"end: MixFS: mean RMS {metrics['rms_mean'][-1]:.4f}  95% CI [{lo:.4f}, {hi:.4f}] "
            f"after 20 samples ({metrics['rms_mean'][0]:.4f} after 10) over 2 runs") in done.stderr
    assert done.stdout.splitlines() == [
        "MixFS: 2 runs, N_smp1 = 10 to 20",
        f"  RMS at N_smp1 = 10: {metrics['rms_mean'][0]:.4f}  95% CI "
        f"[{metrics['rms_ci95'][0][0]:.4f}, {metrics['rms_ci95'][1][0]:.4f}]",
        f"  RMS at N_smp1 = 20: {metrics['rms_mean'][1]:.4f}  95% CI [{lo:.4f}, {hi:.4f}]",
        "  overrides: runs=2 n_samples=[10,20]"]


def test_the_app_refuses_a_bad_value(tmp_path):
    done = run_app(tmp_path, "runs=2", "n_samples=[10,20]", "alpha=-1")
    assert done.returncode != 0
    assert "'alpha'" in done.stderr
    assert not (tmp_path / "job" / "metrics.json").exists()


# --- the paper's claim: MixFS is more accurate than Simple at every N_smp1 ----------------------

def mean_rms(compose_cfg, model: str, n_samples) -> np.ndarray:
    cfg = compose_cfg(f"model={model}", runs=10, n_samples=n_samples)
    return np.array(train(cfg)["rms_mean"])


@pytest.mark.parametrize("mixfs", ["mixfs", "mixfs_autograd"])
def test_mixfs_beats_simple_reduced(compose_cfg, mixfs):
    n_samples = [10, 50, 200, 1000]
    simple, mix = mean_rms(compose_cfg, "simple", n_samples), mean_rms(compose_cfg, mixfs,
                                                                       n_samples)
    assert np.all(mix < simple), (mix, simple)


@pytest.mark.slow
@pytest.mark.parametrize("mixfs", ["mixfs", "mixfs_autograd"])
def test_mixfs_beats_simple_at_every_n(compose_cfg, mixfs):
    n_samples = list(range(10, 2001, 10))
    simple, mix = mean_rms(compose_cfg, "simple", n_samples), mean_rms(compose_cfg, mixfs,
                                                                       n_samples)
    assert len(simple) == 200
    assert np.all(mix < simple), np.array(n_samples)[mix >= simple]
