"""NGnet features (eq. 3) against densities worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mixfs_torch.features import NGnet
from mixfs_torch.seeding import run_generators

# every test here is in the quick tier (make check)
pytestmark = pytest.mark.quick

F64 = torch.float64


def gauss_1d(x: float, mu: float, var: float) -> float:
    """The 1-D Gaussian density, normalising factor included."""
    return math.exp(-((x - mu) ** 2) / (2 * var)) / math.sqrt(2 * math.pi * var)


def gauss_2d(x: tuple[float, float], mu: tuple[float, float],
             cov: tuple[tuple[float, float], tuple[float, float]]) -> float:
    """The 2-D Gaussian density with a full covariance ``[[a, b], [b, c]]``, by hand."""
    (a, b), (_, c) = cov
    det = a * c - b * b
    v0, v1 = x[0] - mu[0], x[1] - mu[1]
    mahalanobis = (c * v0 * v0 - 2 * b * v0 * v1 + a * v1 * v1) / det
    return math.exp(-0.5 * mahalanobis) / (2 * math.pi * math.sqrt(det))


def normalise(g: list[float]) -> list[float]:
    total = sum(g)
    return [gi / total for gi in g]


def ngnet_numpy(x: np.ndarray, centres: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """Eq. (3) in numpy for one run: ``x [N, D]``, ``centres [K, D]``, ``covs [K, D, D]``."""
    diff = x[:, None, :] - centres[None]  # [N, K, D]
    prec = np.linalg.inv(covs)
    maha = np.einsum("nkd,kde,nke->nk", diff, prec, diff)
    logp = -0.5 * maha - 0.5 * np.log(np.linalg.det(covs))[None]
    logp -= logp.max(axis=-1, keepdims=True)
    p = np.exp(logp)
    return p / p.sum(-1, keepdims=True)


def random_basis(rng: np.random.Generator, runs: int, k: int, d: int):
    centres = rng.uniform(-1, 1, size=(runs, k, d))
    a = rng.normal(size=(runs, k, d, d)) * 0.4
    covs = a @ np.swapaxes(a, -1, -2) + 0.05 * np.eye(d)
    return centres, covs


def net_of(centres: np.ndarray, covs: np.ndarray) -> NGnet:
    return NGnet(torch.tensor(centres, dtype=F64), torch.tensor(covs, dtype=F64))


# --- two units by hand -----------------------------------------------------------------------

MU_1D, VAR_1D = (-0.5, 1.0), (0.25, 1.0)


@pytest.mark.parametrize("x", [-2.0, -0.5, 0.0, 0.37, 1.0, 2.5])
def test_two_units_1d_match_hand_densities(x):
    expected = normalise([gauss_1d(x, m, v) for m, v in zip(MU_1D, VAR_1D, strict=True)])
    net = NGnet(torch.tensor([[[MU_1D[0]], [MU_1D[1]]]], dtype=F64),
                torch.tensor([[[[VAR_1D[0]]], [[VAR_1D[1]]]]], dtype=F64))
    phi = net(torch.tensor([[x]], dtype=F64))
    assert phi.shape == (1, 2)
    assert phi[0].tolist() == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_normalising_factor_matters_in_the_1d_case():
    # at the midpoint of the two centres with equal Mahalanobis distance the units tie only
    # without |Sigma|^-1/2; with it the narrow unit (variance 0.25) gets twice the weight
    x = -0.5 + 1.5 * math.sqrt(0.25) / (math.sqrt(0.25) + 1.0)
    net = NGnet(torch.tensor([[[MU_1D[0]], [MU_1D[1]]]], dtype=F64),
                torch.tensor([[[[VAR_1D[0]]], [[VAR_1D[1]]]]], dtype=F64))
    phi = net(torch.tensor([[x]], dtype=F64))[0]
    assert phi.tolist() == pytest.approx([2 / 3, 1 / 3], rel=1e-12)


MU_2D = ((0.0, 0.0), (1.0, -0.5))
COV_2D = (((1.0, 0.6), (0.6, 2.0)), ((0.5, -0.2), (-0.2, 0.3)))


@pytest.mark.parametrize("x", [(0.0, 0.0), (0.5, -0.3), (1.0, -0.5), (-1.2, 2.0), (2.0, 1.0)])
def test_two_units_2d_full_covariance_match_hand_densities(x):
    g = [gauss_2d(x, m, c) for m, c in zip(MU_2D, COV_2D, strict=True)]
    expected = normalise(g)
    # the determinants differ (1.64 vs 0.11): dropping |Sigma|^-1/2 would change the answer
    without_factor = normalise([gi * math.sqrt(1.64 if i == 0 else 0.11) for i, gi in
                                enumerate(g)])
    assert abs(without_factor[0] - expected[0]) > 1e-3
    net = NGnet(torch.tensor([MU_2D], dtype=F64), torch.tensor([COV_2D], dtype=F64))
    phi = net(torch.tensor([[x]], dtype=F64))
    assert phi.shape == (1, 1, 2)
    assert phi[0, 0].tolist() == pytest.approx(expected, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("sigma, cov", [
    (0.3, ((0.3, 0.0), (0.0, 0.3))),
    ([0.3, 0.8], ((0.3, 0.0), (0.0, 0.8))),
    ([[0.5, 0.1], [0.1, 0.4]], ((0.5, 0.1), (0.1, 0.4))),
])
def test_from_centres_reads_sigma_as_a_variance(sigma, cov):
    centres = [(-0.5, 0.0), (0.4, 0.3), (0.0, -0.6)]
    x = (0.1, -0.2)
    expected = normalise([gauss_2d(x, m, cov) for m in centres])
    net = NGnet.from_centres(centres, sigma, runs=2)
    phi = net(torch.tensor([[x], [x]], dtype=F64))
    assert phi.dtype == F64
    for r in range(2):
        assert phi[r, 0].tolist() == pytest.approx(expected, rel=1e-12)


def test_paper_1d_basis():
    mus = [-2.0, -1.0, 0.0, 1.0, 2.0]
    net = NGnet.from_centres([[m] for m in mus], 1 / 9)
    for x in (-2.5, -0.3, 0.5, 1.9):
        expected = normalise([gauss_1d(x, m, 1 / 9) for m in mus])
        assert net(torch.tensor([[x]], dtype=F64))[0].tolist() == pytest.approx(expected,
                                                                               rel=1e-10)


# --- a valid distribution everywhere ---------------------------------------------------------

def test_features_are_a_distribution():
    rng = np.random.default_rng(1)
    centres, covs = random_basis(rng, runs=2, k=10, d=3)
    net = net_of(centres, covs)
    x = torch.tensor(rng.uniform(-3, 3, size=(2, 50, 3)), dtype=F64)
    phi = net(x)
    assert phi.shape == (2, 50, 10)
    assert torch.all(phi >= 0) and torch.all(phi <= 1)
    torch.testing.assert_close(phi.sum(-1), torch.ones(2, 50, dtype=F64), rtol=0, atol=1e-12)


@pytest.mark.parametrize("x", [101.0, -100.0, 1e4])
def test_far_away_the_wider_unit_wins_1d(x):
    # unit 0: centre 0, variance 4 (wide); unit 1: centre 1, variance 0.25 (narrow).
    # Far from both, exp(-d^2/2v) underflows for both units in float64; the log-density ratio
    # says the wide unit wins whichever centre is nearer.
    log_g = [-(x - 0.0) ** 2 / (2 * 4.0) - 0.5 * math.log(4.0),
             -(x - 1.0) ** 2 / (2 * 0.25) - 0.5 * math.log(0.25)]
    assert gauss_1d(x, 0.0, 4.0) == 0.0 == gauss_1d(x, 1.0, 0.25)  # naively 0 / 0
    net = NGnet(torch.tensor([[[0.0], [1.0]]], dtype=F64),
                torch.tensor([[[[4.0]], [[0.25]]]], dtype=F64))
    phi = net(torch.tensor([[x]], dtype=F64))[0]
    assert torch.isfinite(phi).all()
    assert float(phi.sum()) == pytest.approx(1.0, abs=1e-15)
    assert int(phi.argmax()) == 0
    assert log_g[1] - log_g[0] < -1000  # so the loser's weight is below 1e-300
    assert float(phi[0]) == 1.0 and float(phi[1]) < 1e-300


def test_far_away_equal_units_keep_their_exact_ratio():
    # equal variances 1 at -1 and +1: log G_0 - log G_1 = -((x+1)^2 - (x-1)^2)/2 = -2x.
    # At x = 101 both densities underflow (exp(-5000)), but phi_0 = 1 / (1 + e^{2x}) is exact.
    x = 101.0
    net = NGnet.from_centres([[-1.0], [1.0]], 1.0)
    phi = net(torch.tensor([[x]], dtype=F64))[0]
    expected0 = math.exp(-2 * x) / (1 + math.exp(-2 * x))
    assert float(phi[0]) == pytest.approx(expected0, rel=1e-9)
    assert float(phi[1]) == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize("direction, winner", [((1.0, 0.0), 0), ((-1.0, 0.0), 0),
                                               ((0.0, 1.0), 1), ((0.0, -1.0), 1),
                                               ((0.8, 0.6), 0), ((0.6, 0.8), 1)])
def test_far_away_the_winner_follows_the_covariances_2d(direction, winner):
    # unit 0 is wide along x1 (diag(4, 0.25)), unit 1 wide along x2 (diag(0.25, 4)); 100 units
    # away from both, the unit with the smaller Mahalanobis distance in that direction wins:
    # v^T P_0 v = v1^2/4 + 4 v2^2 against 4 v1^2 + v2^2/4
    t = 100.0
    x = (t * direction[0], t * direction[1])
    net = NGnet(torch.tensor([[[0.2, 0.1], [-0.1, -0.2]]], dtype=F64),
                torch.tensor([[[[4.0, 0.0], [0.0, 0.25]], [[0.25, 0.0], [0.0, 4.0]]]],
                             dtype=F64))
    phi = net(torch.tensor([[x]], dtype=F64))[0, 0]
    assert torch.isfinite(phi).all()
    assert float(phi.sum()) == pytest.approx(1.0, abs=1e-15)
    assert int(phi.argmax()) == winner
    assert float(phi[winner]) == pytest.approx(1.0, abs=1e-12)


# --- batching ---------------------------------------------------------------------------------

def test_batched_over_runs_equals_a_loop_over_runs():
    rng = np.random.default_rng(2)
    centres, covs = random_basis(rng, runs=3, k=4, d=2)
    net = net_of(centres, covs)
    points = rng.uniform(-1.5, 1.5, size=(7, 2))
    x = torch.tensor(np.broadcast_to(points, (3, 7, 2)).copy(), dtype=F64)
    phi = net(x)
    for r in range(3):
        single = net_of(centres[r:r + 1], covs[r:r + 1])(x[r:r + 1])[0]
        torch.testing.assert_close(phi[r], single, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(phi[r].numpy(), ngnet_numpy(points, centres[r], covs[r]),
                                   rtol=1e-10, atol=1e-14)
    # each run really uses its own basis: the same states give different features
    assert not torch.allclose(phi[0], phi[1])


def test_the_runs_index_picks_each_rows_basis():
    rng = np.random.default_rng(3)
    centres, covs = random_basis(rng, runs=3, k=4, d=2)
    net = net_of(centres, covs)
    runs = torch.tensor([2, 0, 2, 1])
    points = rng.uniform(-1, 1, size=(4, 5, 2))
    phi = net(torch.tensor(points, dtype=F64), runs=runs)
    assert phi.shape == (4, 5, 4)
    for b, r in enumerate(runs.tolist()):
        np.testing.assert_allclose(phi[b].numpy(), ngnet_numpy(points[b], centres[r], covs[r]),
                                   rtol=1e-10, atol=1e-14)


def test_extra_batch_dims():
    rng = np.random.default_rng(4)
    centres, covs = random_basis(rng, runs=2, k=5, d=2)
    net = net_of(centres, covs)
    points = rng.uniform(-1, 1, size=(2, 3, 4, 2))
    phi = net(torch.tensor(points, dtype=F64))
    assert phi.shape == (2, 3, 4, 5)
    for r in range(2):
        expected = ngnet_numpy(points[r].reshape(-1, 2), centres[r], covs[r]).reshape(3, 4, 5)
        np.testing.assert_allclose(phi[r].numpy(), expected, rtol=1e-10, atol=1e-14)


def test_state_of_the_wrong_shape_is_refused():
    net = NGnet.from_centres([[0.0, 0.0], [1.0, 1.0]], 0.5, runs=2)
    with pytest.raises(ValueError):
        net(torch.zeros(3, 4, 2, dtype=F64))  # 3 runs for a 2-run basis
    with pytest.raises(ValueError):
        net(torch.zeros(2, 4, 3, dtype=F64))  # D = 3 for a 2-D basis


# --- the 8 x 8 grid of section 5.1 -----------------------------------------------------------

H = 2 / 7


def precisions(net: NGnet) -> torch.Tensor:
    """``Sigma^-1 [R, K, D, D]`` read off the log-densities, which are exactly quadratic:
    ``l(mu + u) - l(mu) = -u^T P u / 2``."""
    mu = net.centres
    r, k, d = mu.shape
    eye = torch.eye(d, dtype=F64)

    def drop(u: torch.Tensor) -> torch.Tensor:  # [D] -> [R, K]: l_k(mu_k + u) - l_k(mu_k)
        at = torch.diagonal(net.log_densities(mu + u), dim1=-2, dim2=-1)
        return at - torch.diagonal(net.log_densities(mu), dim1=-2, dim2=-1)

    p = torch.zeros(r, k, d, d, dtype=F64)
    for a in range(d):
        p[..., a, a] = -2 * drop(eye[a])
    for a in range(d):
        for b in range(a + 1, d):
            both = -2 * drop(eye[a] + eye[b])
            p[..., a, b] = p[..., b, a] = (both - p[..., a, a] - p[..., b, b]) / 2
    return p


def grid_stds(net: NGnet) -> torch.Tensor:
    """Per-axis standard deviations ``[R, K, D]`` of an axis-aligned basis."""
    p = precisions(net)
    off = p - torch.diag_embed(torch.diagonal(p, dim1=-2, dim2=-1))
    assert off.abs().max() < 1e-8, "the grid's covariances must be axis-aligned"
    return torch.diagonal(p, dim1=-2, dim2=-1).rsqrt()


def grid(runs: int, seed: int = 0, first_run: int = 0, noise: float = 1.0) -> NGnet:
    gens = run_generators(seed, runs, first_run) if noise > 0 else None
    return NGnet.grid(runs, [8, 8], [-1.0, -1.0], [1.0, 1.0], noise=noise, generators=gens)


def test_clean_grid():
    net = grid(runs=2, noise=0.0)
    assert net.centres.shape == (2, 64, 2)
    line = np.linspace(-1, 1, 8)
    for r in range(2):
        c = net.centres[r].numpy()
        for axis in range(2):
            np.testing.assert_allclose(np.unique(c[:, axis].round(12)), line, atol=1e-12)
        # all 64 (x1, x2) pairs occur once: the full product grid
        assert len({(round(a, 9), round(b, 9)) for a, b in c}) == 64
    np.testing.assert_allclose(grid_stds(net).numpy(), np.full((2, 64, 2), 0.4 * H), rtol=1e-9)
    # and the features are eq. (3) with those centres and covariances
    rng = np.random.default_rng(5)
    points = rng.uniform(-1.2, 1.2, size=(9, 2))
    phi = net(torch.tensor(np.stack([points, points]), dtype=F64))
    covs = np.broadcast_to(np.eye(2) * (0.4 * H) ** 2, (64, 2, 2))
    np.testing.assert_allclose(phi[1].numpy(), ngnet_numpy(points, net.centres[1].numpy(), covs),
                               rtol=1e-9, atol=1e-14)


def test_noisy_grid_stays_within_the_spec_bounds():
    clean = grid(runs=4, noise=0.0)
    noisy = grid(runs=4, seed=7)
    shift = (noisy.centres - clean.centres) / H
    assert shift.abs().max() <= 0.1 + 1e-12
    assert shift.abs().max() > 0.09  # 512 uniform draws: some come close to the bound
    factor = grid_stds(noisy) / (0.4 * H)
    assert factor.min() >= 0.7 - 1e-9 and factor.max() <= 1.3 + 1e-9
    assert factor.min() < 0.72 and factor.max() > 1.28
    # |Sigma|^-1/2 is part of the log-density: l_k(mu_k) - l_j(mu_j) = -(log|S_k| - log|S_j|)/2
    logdet = -torch.logdet(precisions(noisy))  # [R, K]
    at_centre = torch.diagonal(noisy.log_densities(noisy.centres), dim1=-2, dim2=-1)
    torch.testing.assert_close(at_centre - at_centre[:, :1], -0.5 * (logdet - logdet[:, :1]),
                               rtol=0, atol=1e-9)


def test_grid_noise_is_drawn_from_the_runs_seed():
    a, b = grid(runs=3, seed=11), grid(runs=3, seed=11)
    torch.testing.assert_close(a.centres, b.centres, rtol=0, atol=0)
    torch.testing.assert_close(grid_stds(a), grid_stds(b), rtol=0, atol=0)
    # different runs draw different bases, and so does another seed
    assert not torch.allclose(a.centres[0], a.centres[1])
    assert not torch.allclose(grid_stds(a)[0], grid_stds(a)[1])
    assert not torch.allclose(grid(runs=3, seed=12).centres, a.centres)
    # run 2 of a batch is the single run with first_run=2
    single = grid(runs=1, seed=11, first_run=2)
    torch.testing.assert_close(single.centres[0], a.centres[2], rtol=0, atol=0)
    torch.testing.assert_close(grid_stds(single)[0], grid_stds(a)[2], rtol=0, atol=1e-12)


def test_noisy_grid_needs_a_generator_per_run():
    with pytest.raises(ValueError):
        NGnet.grid(2, [8, 8], [-1.0, -1.0], [1.0, 1.0], noise=1.0)
    with pytest.raises(ValueError):
        NGnet.grid(2, [8, 8], [-1.0, -1.0], [1.0, 1.0], generators=run_generators(0, 1))


# --- far units: exactly 0 beyond the floor, the exact softmax above it -------------------------

@pytest.mark.parametrize("dtype, gap_zero, gap_kept", [(torch.float64, 720.0, 690.0),
                                                       (torch.float32, 85.0, 70.0)])
def test_units_far_below_the_largest_get_exactly_zero(dtype, gap_zero, gap_kept):
    # Equal variances 1 at 0 and at c: at x = 0 the log-density gap is c^2 / 2. The floor is
    # log(tiny) + 8: -700.4 in float64, -79.3 in float32.
    floor = math.log(torch.finfo(dtype).tiny) + 8.0
    assert -gap_zero < floor < -gap_kept
    for gap, zero in ((gap_zero, True), (gap_kept, False)):
        net = NGnet.from_centres([[0.0], [math.sqrt(2 * gap)]], 1.0, dtype=dtype)
        phi = net(torch.zeros(1, 1, dtype=dtype))[0]
        assert float(phi[0]) == 1.0
        if zero:
            assert float(phi[1]) == 0.0  # exactly: the exact value is below e^8 tiny
        else:
            assert float(phi[1]) == pytest.approx(math.exp(-gap), rel=1e-5)


def test_features_under_autograd_equal_those_without():
    # The in-place path (no graph) and the out-of-place one (autograd records) compute the
    # same numbers, far units included.
    rng = np.random.default_rng(7)
    centres, covs = random_basis(rng, runs=3, k=6, d=2)
    net = net_of(centres, covs)
    x = torch.tensor(rng.uniform(-40, 40, size=(3, 50, 2)))
    with torch.no_grad():
        plain = net(x)
    x_grad = x.clone().requires_grad_(True)
    recorded = net(x_grad)
    assert recorded.requires_grad
    assert torch.equal(plain, recorded.detach())
    assert int((plain == 0).sum()) > 0  # the case has far units
    (grad,) = torch.autograd.grad(recorded[..., 0].sum(), x_grad)
    assert torch.isfinite(grad).all()
