"""The O(T) responses of the discretised system against the (2, T, T) kernels, the recurrence
itself, and construction at long time grids."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchdmp import DMP, integrator

F64 = torch.float64


def sequential_response(steps: integrator.StepMatrices, f: np.ndarray) -> np.ndarray:
    """z_{i+1} = Φ z_i + Γ₀ f_i + Γ₁ f_{i+1} from z₀ = 0, one step at a time: (2, T, n)."""
    phi, g0, g1 = steps.phi.numpy(), steps.g0.numpy(), steps.g1.numpy()
    z = np.zeros((f.shape[0], 2, f.shape[1]))
    for i in range(f.shape[0] - 1):
        z[i + 1] = phi @ z[i] + np.outer(g0, f[i]) + np.outer(g1, f[i + 1])
    return z.transpose(1, 0, 2)


@pytest.mark.parametrize("n_samples", [1, 2, 3, 7, 64, 150, 333])
@pytest.mark.parametrize(("tau", "dt"), [(1.0, 0.01), (2.5, 1 / 300), (0.5, 0.02)])
def test_forced_response_equals_the_quadratic_kernels(n_samples: int, tau: float, dt: float):
    steps = integrator.step_matrices(25.0, 6.25, tau, dt)
    gen = torch.Generator().manual_seed(n_samples)
    f = torch.randn(n_samples, 5, generator=gen, dtype=F64)
    kernels = integrator.response_kernels(steps, n_samples)
    expected = kernels.forced @ f  # (2, T, 5), O(T²)
    got = integrator.forced_response(steps, f)
    assert got.shape == (2, n_samples, 5) and got.dtype == F64
    torch.testing.assert_close(got, expected, atol=1e-12, rtol=0)
    torch.testing.assert_close(integrator.state_powers(steps, n_samples), kernels.free)


def test_forced_response_follows_the_recurrence_over_long_grids() -> None:
    """T = 5000: the doubling equals the step-by-step recurrence (no growth of errors)."""
    steps = integrator.step_matrices(25.0, 6.25, 1.0, 1e-4)
    gen = torch.Generator().manual_seed(1)
    f = torch.randn(5000, 3, generator=gen, dtype=F64).cumsum(0)  # a wandering forcing term
    expected = sequential_response(steps, f.numpy())
    got = integrator.forced_response(steps, f).numpy()
    np.testing.assert_allclose(got, expected, atol=1e-12 * np.abs(expected).max(), rtol=0)
    phi = steps.phi.numpy()
    np.testing.assert_allclose(
        integrator.state_powers(steps, 5000)[4999].numpy(),
        np.linalg.matrix_power(phi, 4999),
        atol=1e-13,
    )


def test_dmp_forced_basis_equals_kernels_times_basis() -> None:
    """What the DMP keeps, (2, T, B), is the (2, T, T) kernels applied to its basis."""
    for forcing_end in ("vanish", "decay"):
        dmp = DMP(3, 12, duration=1.2, dt=1 / 250, forcing_end=forcing_end, dtype=F64)
        kernels = integrator.response_kernels(dmp._steps, dmp.n_samples)
        torch.testing.assert_close(
            dmp._forced_basis, kernels.forced @ dmp.basis, atol=1e-12, rtol=0
        )
        torch.testing.assert_close(dmp._free, kernels.free, atol=1e-13, rtol=0)


def test_construction_at_t_20000_is_linear_in_t() -> None:
    """20 000 samples (the (2, T, T) kernels alone would take 6.4 GB): the constants take
    O(T·B) memory, and the roll-out satisfies the exact recurrence at every step."""
    dt = 1.5 / 20_000
    dmp = DMP(2, 10, dt=dt, start=[0.0, 0.1], goal=[1.0, -0.5], forcing_gain=156.25, dtype=F64)
    assert dmp.n_samples == 20_000
    numbers = sum(b.numel() for b in dmp.buffers())
    # (4 + 4 B) T for grid, phase, kernels and responses, 4 (B + 3) T for the output maps,
    # three times the output maps, basis and responses for their reproducible splits
    assert numbers < (8 + 8 * 10 + 12 + 3 * (4 * 13 + 3 * 10)) * dmp.n_samples  # not T²
    theta = 2.0 * torch.randn(2, 10, generator=torch.Generator().manual_seed(2), dtype=F64)
    with torch.no_grad():
        out = dmp(theta=theta)
    steps = dmp._steps
    y = (out.positions - dmp.goal.detach()).T  # (D, T)
    v = dmp.tau * out.velocities.T
    f = out.forcing.T
    phi, g0, g1 = steps.phi, steps.g0, steps.g1
    y_next = phi[0, 0] * y[:, :-1] + phi[0, 1] * v[:, :-1] + g0[0] * f[:, :-1] + g1[0] * f[:, 1:]
    v_next = phi[1, 0] * y[:, :-1] + phi[1, 1] * v[:, :-1] + g0[1] * f[:, :-1] + g1[1] * f[:, 1:]
    torch.testing.assert_close(y[:, 1:], y_next, atol=1e-12, rtol=0)
    torch.testing.assert_close(v[:, 1:], v_next, atol=1e-10, rtol=0)
    # θ = 0: the closed-form critically damped spring over the whole grid
    with torch.no_grad():
        free = dmp().positions[:, 0].numpy()
    t = dmp.time.numpy()
    omega = dmp.alpha / (2 * dmp.tau)
    expected = 1.0 + (-1.0 - omega * t) * np.exp(-omega * t)
    np.testing.assert_allclose(free, expected, atol=1e-11)


def test_negligible_powers_stop_the_doubling_without_changing_the_result() -> None:
    """A grid long enough for Φ^L to underflow (200 s at 100 Hz): still the reference."""
    steps = integrator.step_matrices(25.0, 6.25, 1.0, 0.01)
    f = torch.rand(20_000, 2, generator=torch.Generator().manual_seed(3), dtype=F64)
    # the doubling stops at L = 8192 < T instead of going on to 16384
    assert float(torch.linalg.matrix_power(steps.phi, 8192).abs().max()) < 1e-250
    expected = sequential_response(steps, f.numpy())
    got = integrator.forced_response(steps, f).numpy()
    np.testing.assert_allclose(got, expected, atol=1e-14, rtol=0)
    assert math.isfinite(float(got.max()))
