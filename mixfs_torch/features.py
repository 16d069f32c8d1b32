"""Normalised Gaussian network (NGnet) features, eq. (3), batched over runs.

Every run owns its own basis: centres ``mu [R, K, D]`` and covariances ``[R, K, D, D]``. The
features of a state are the softmax over the units' log-densities, so a state far from every
centre still gives a finite vector that sums to one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from mixfs_torch.kernels.twins import has_twin


@has_twin
class NGnet(nn.Module):
    """``phi_k(x) = G(x; mu_k, Sigma_k) / sum_k' G(x; mu_k', Sigma_k')`` (eq. 3).

    ``G`` is the Gaussian density, the ``|Sigma|^-1/2`` factor included.

    Args:
        centres: ``[R, K, D]`` unit centres ``mu_k`` per run.
        covariances: ``[R, K, D, D]`` full, symmetric positive-definite covariances ``Sigma_k``.

    Calling the module maps states ``x [R, ..., D]`` to features ``[R, ..., K]``.

    Each log-density is a quadratic form in ``x``, so all of them are one matrix product of the
    monomials ``(x_d x_e, x_d, 1)`` with per-unit coefficients: the features of many states cost
    one batched ``matmul`` and a softmax. In float64 the expansion loses nothing that matters
    (the error grows like ``|x|^2 * 1e-16``); in float32 it is about ``1e-5`` in the log-density
    inside the area.
    """

    centres: torch.Tensor
    covariances: torch.Tensor
    coefficients: torch.Tensor

    def __init__(self, centres: torch.Tensor, covariances: torch.Tensor) -> None:
        super().__init__()
        if centres.dim() != 3 or centres.shape[1] < 1:
            raise ValueError(f"centres must be [R, K, D] with K >= 1, got shape "
                             f"{tuple(centres.shape)}")
        r, k, d = centres.shape
        if covariances.shape != (r, k, d, d):
            raise ValueError(
                f"covariances must be [R, K, D, D] = {[r, k, d, d]}, "
                f"got shape {tuple(covariances.shape)}"
            )
        chol = torch.linalg.cholesky(covariances)  # raises if some Sigma_k is not SPD
        precision = torch.cholesky_inverse(chol)  # [R, K, D, D]
        # log G = -0.5 x'Px + (P mu)'x - 0.5 mu'P mu - 0.5 log|Sigma| (+ a constant that cancels)
        linear = (precision @ centres.unsqueeze(-1)).squeeze(-1)  # [R, K, D]
        constant = (-0.5 * (centres * linear).sum(-1)
                    - torch.diagonal(chol, dim1=-2, dim2=-1).log().sum(-1))  # [R, K]
        coefficients = torch.cat([-0.5 * precision.reshape(r, k, d * d), linear,
                                  constant.unsqueeze(-1)], dim=-1)  # [R, K, D*D + D + 1]
        self.register_buffer("centres", centres.clone())
        self.register_buffer("covariances", covariances.clone())
        self.register_buffer("coefficients", coefficients.transpose(1, 2).contiguous())
        self.kernels = None  # the compiled twin of forward (mixfs_torch.kernels)

    @property
    def runs(self) -> int:
        return self.centres.shape[0]

    @property
    def n_units(self) -> int:
        return self.centres.shape[1]

    @property
    def state_dim(self) -> int:
        return self.centres.shape[2]

    def log_densities(self, x: torch.Tensor, runs: torch.Tensor | None = None) -> torch.Tensor:
        """Log ``G(x; mu_k, Sigma_k)`` up to a constant: ``[R, ..., D] -> [R, ..., K]``.

        With ``runs`` (a ``[B]`` index tensor), ``x`` is ``[B, ..., D]`` and row ``b`` uses the
        basis of run ``runs[b]``; the transition matrix needs that for a few (run, action) pairs.

        The quadratic form expanded in monomials of ``x``, with ``P_k = Sigma_k^-1``::

            log G(x; mu_k, Sigma_k) = -0.5 (x - mu_k)' P_k (x - mu_k) - 0.5 log|Sigma_k| + c
                = sum_de (-0.5 P_k[d, e]) x_d x_e + sum_d (P_k mu_k)_d x_d
                  + (-0.5 mu_k' P_k mu_k - 0.5 log|Sigma_k|) + c

        so ``log G[r, n, k] = monomials[r, n, :] . coefficients[r, :, k]`` with
        ``monomials[r, n, :] = (x_d x_e for d, e; x_d for d; 1)`` of the ``n``-th state,
        ``[R, N, D*D + D + 1]``, and ``coefficients [R, D*D + D + 1, K]`` made in ``__init__``
        in the same order (``log|Sigma_k|`` from the Cholesky factor's diagonal).
        """
        coefficients = (self.coefficients if runs is None
                        else self.coefficients.index_select(0, runs))
        r, d, k = coefficients.shape[0], self.state_dim, self.n_units
        if x.shape[0] != r or x.shape[-1] != d:
            raise ValueError(f"x must be [R={r}, ..., D={d}], got shape {tuple(x.shape)}")
        flat = x.reshape(r, -1, d)  # [R, N, D]
        n = flat.shape[1]
        monomials = torch.cat([(flat.unsqueeze(-1) * flat.unsqueeze(-2)).reshape(r, n, d * d),
                               flat, flat.new_ones(r, n, 1)], dim=-1)  # [R, N, D*D + D + 1]
        return (monomials @ coefficients).reshape(*x.shape[:-1], k)

    def forward(self, x: torch.Tensor, runs: torch.Tensor | None = None) -> torch.Tensor:
        """Features of ``x [R, ..., D]``, ``[R, ..., K]``.

        The softmax is written out: on the CPU it is about twice as fast in float64. A unit
        whose log-density lies more than ``-log(tiny) - 8`` below the largest (700 in float64,
        79 in float32) gets exactly 0 where its value would be below ``3000 tiny`` (1e-304 in
        float64): ``exp`` takes a slow path on the CPU there, 30 times slower, and a transition
        matrix holds thousands of such far units.
        """
        if self.kernels is not None and runs is None and not x.requires_grad \
                and x.dtype == self.kernels.dtype and x.device.type == "cpu":
            return self.kernels.features(self.coefficients, x)
        logp = self.log_densities(x, runs)
        floor = math.log(torch.finfo(logp.dtype).tiny) + 8.0
        if logp.requires_grad:  # autograd records this: no in-place steps
            g = torch.threshold((logp - logp.amax(dim=-1, keepdim=True)).clamp(min=floor).exp(),
                                math.exp(floor), 0.0)
            return g / g.sum(dim=-1, keepdim=True)
        # the same operations in place: the arrays of a transition matrix are large
        g = logp.sub_(logp.amax(dim=-1, keepdim=True)).clamp_(min=floor).exp_()
        torch.threshold_(g, math.exp(floor), 0.0)  # the clamped units (and only those) to 0
        return g.div_(g.sum(dim=-1, keepdim=True))

    @classmethod
    def from_centres(
        cls,
        centres: Sequence[Sequence[float]] | torch.Tensor,
        sigma: float | Sequence[float] | torch.Tensor,
        runs: int = 1,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
    ) -> NGnet:
        """The same basis for every run: ``centres [K, D]`` and one covariance for all units.

        ``sigma`` is a variance (a scalar: ``sigma * I``), a vector of per-axis variances, or a
        full ``[D, D]`` matrix. The 1-D task of section 4 is
        ``NGnet.from_centres([[-2], [-1], [0], [1], [2]], 1 / 9)``.
        """
        mu = torch.as_tensor(centres, dtype=dtype, device=device)
        if mu.dim() == 1:
            mu = mu.unsqueeze(-1)
        k, d = mu.shape
        cov = torch.as_tensor(sigma, dtype=dtype, device=device)
        if cov.dim() == 0:
            cov = cov * torch.eye(d, dtype=dtype, device=device)
        elif cov.dim() == 1:
            cov = torch.diag(cov)
        return cls(mu.expand(runs, k, d), cov.expand(runs, k, d, d))

    @classmethod
    def grid(
        cls,
        runs: int,
        n_per_axis: Sequence[int],
        low: Sequence[float],
        high: Sequence[float],
        std_scale: float = 0.4,
        noise: float = 1.0,
        centre_noise: float = 0.1,
        std_noise: float = 0.3,
        max_units: int | None = None,
        generators: Sequence[torch.Generator] | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
    ) -> NGnet:
        """A grid of units with per-run noise on centres and covariances (section 5.1).

        Centres start on ``linspace(low, high, n)`` per axis (spacing ``h``) with standard
        deviation ``std_scale * h`` on each axis. Each centre coordinate then moves by
        ``U(-c h, c h)`` with ``c = noise * centre_noise`` and each axis's standard deviation is
        multiplied by ``U(1 - s, 1 + s)`` with ``s = noise * std_noise``: with the defaults,
        ``U(-0.1 h, 0.1 h)`` and ``U(0.7, 1.3)``. ``noise=0`` gives the clean grid. Run ``r``
        draws its noise from ``generators[r]`` (on the CPU, so a seed gives the same basis on
        every device); the covariances stay axis-aligned.
        """
        from mixfs_torch.rules import BadValue, check_args
        from mixfs_torch.schema import GridFeaturesConfig  # the rule of every argument

        check_args(GridFeaturesConfig, n_per_axis=n_per_axis, std_scale=std_scale, noise=noise)
        if isinstance(n_per_axis, int):
            n_per_axis = [n_per_axis] * len(low)  # one count for every axis
        n_per_axis = list(n_per_axis)
        if not (len(n_per_axis) == len(low) == len(high)):
            raise BadValue("n_per_axis", n_per_axis,
                           f"one count per state axis ({len(low)}), as low and high have")
        if max_units is not None and math.prod(n_per_axis) > max_units:
            raise BadValue("n_per_axis", n_per_axis,
                           f"at most max_units = {max_units} units in all, but "
                           f"{' x '.join(map(str, n_per_axis))} = {math.prod(n_per_axis)} "
                           "(each model holds K x K matrices per run and action)")
        axes = [torch.linspace(lo, hi, n, dtype=torch.float64) for n, lo, hi in
                zip(n_per_axis, low, high, strict=True)]
        spacing = torch.tensor([(hi - lo) / (n - 1) for n, lo, hi in
                                zip(n_per_axis, low, high, strict=True)], dtype=torch.float64)
        mesh = torch.meshgrid(*axes, indexing="ij")
        base = torch.stack([m.reshape(-1) for m in mesh], dim=-1)  # [K, D], last axis fastest
        k, d = base.shape
        centres = base.expand(runs, k, d).clone()
        std = (std_scale * spacing).expand(runs, k, d).clone()
        if noise > 0:
            if generators is None or len(generators) != runs:
                raise ValueError("grid noise needs one torch.Generator per run")
            for r, gen in enumerate(generators):
                u_c = torch.rand(k, d, generator=gen, dtype=torch.float64)
                u_s = torch.rand(k, d, generator=gen, dtype=torch.float64)
                centres[r] += (2 * u_c - 1) * noise * centre_noise * spacing
                std[r] *= 1 + (2 * u_s - 1) * noise * std_noise
        cov = torch.diag_embed(std.square())
        return cls(centres.to(dtype=dtype, device=device), cov.to(dtype=dtype, device=device))

