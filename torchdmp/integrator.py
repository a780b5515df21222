"""Exact discretisation of the DMP transformation system (paper Eq. 1).

Per dimension, with y = x − g and the scaled velocity v = τ ẋ, Eq. 1 with Ijspeert's
temporal scaling is the linear system

    d/dt [y, v] = A [y, v] + b u(t),   A = [[0, 1/τ], [−αβ/τ, −α/τ]],   b = [0, 1/τ],

driven by u = f + c: the forcing term f = g_tᵀθ and an optional coupling term c (Eq. 24).
Over one step of length Δt the homogeneous part is integrated exactly (matrix exponential);
the forcing term, known on the whole time grid in advance, is interpolated linearly between
samples (first-order hold); the coupling term, which depends on the current state, is held
constant over the step (zero-order hold):

    z_{i+1} = Φ z_i + Γ₀ f_i + Γ₁ f_{i+1} + Γ_c c_i.

With c = 0 the recurrence is linear in (y₀, v₀, f), so the whole trajectory is one matrix
product with precomputed response kernels (:func:`response_kernels`); with a coupling term it
is evaluated step by step. Both give the same numbers for the same inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class StepMatrices:
    """One step of the discretised system, float64. ``phi`` (2, 2); ``g0``, ``g1``, ``gc`` (2,)."""

    phi: torch.Tensor
    g0: torch.Tensor
    g1: torch.Tensor
    gc: torch.Tensor


def step_matrices(alpha: float, beta: float, tau: float, dt: float) -> StepMatrices:
    """Φ, Γ₀, Γ₁ (first-order hold) and Γ_c (zero-order hold) for one step of length ``dt``.

    Uses Van Loan's augmented matrix exponential: for ż = Az + bu, u̇ = w, ẇ = 0,
    exp(M Δt) with M = [[A, b, 0], [0, 0, 1], [0, 0, 0]] has blocks [Φ, Γ_a, Γ_b], giving
    z(Δt) = Φ z₀ + Γ_a u₀ + Γ_b w. With w = (u₁ − u₀)/Δt: Γ₀ = Γ_a − Γ_b/Δt, Γ₁ = Γ_b/Δt,
    and the zero-order hold is Γ_c = Γ_a.
    """
    m = torch.zeros(4, 4, dtype=torch.float64)
    m[0, 1] = 1.0 / tau
    m[1, 0] = -alpha * beta / tau
    m[1, 1] = -alpha / tau
    m[1, 2] = 1.0 / tau
    m[2, 3] = 1.0
    e = torch.linalg.matrix_exp(m * dt)
    phi, ga, gb = e[:2, :2], e[:2, 2], e[:2, 3]
    return StepMatrices(phi=phi, g0=ga - gb / dt, g1=gb / dt, gc=ga)


@dataclass(frozen=True)
class ResponseKernels:
    """Trajectory of the uncoupled system as linear maps, float64.

    For sample i: y_i = free[i, 0, 0] y₀ + free[i, 0, 1] v₀ + Σ_m forced[0, i, m] f_m and
    v_i = free[i, 1, 0] y₀ + free[i, 1, 1] v₀ + Σ_m forced[1, i, m] f_m.
    ``free`` (T, 2, 2) = Φ^i; ``forced`` (2, T, T), lower triangular in (i, m).
    """

    free: torch.Tensor
    forced: torch.Tensor


def response_kernels(steps: StepMatrices, n_samples: int) -> ResponseKernels:
    """Unroll the recurrence z_{i+1} = Φ z_i + Γ₀ f_i + Γ₁ f_{i+1} into matrices.

    z_i = Φ^i z₀ + Σ_{j<i} Φ^{i−1−j} (Γ₀ f_j + Γ₁ f_{j+1}); the coefficient of f_m is
    Φ^{i−1−m} Γ₀ (if m ≤ i−1) plus Φ^{i−m} Γ₁ (if 1 ≤ m ≤ i).
    """
    powers = [torch.eye(2, dtype=torch.float64)]
    for _ in range(n_samples - 1):
        powers.append(steps.phi @ powers[-1])
    free = torch.stack(powers)  # (T, 2, 2)
    from_g0 = free @ steps.g0  # (T, 2): Φ^n Γ₀
    from_g1 = free @ steps.g1  # (T, 2): Φ^n Γ₁
    idx = torch.arange(n_samples)
    lag = idx[:, None] - idx[None, :]  # (T, T): i − m
    forced = torch.zeros(2, n_samples, n_samples, dtype=torch.float64)
    use0 = lag >= 1
    forced[:, use0] += from_g0[(lag - 1)[use0]].T
    use1 = (lag >= 0) & (idx[None, :] >= 1)
    forced[:, use1] += from_g1[lag[use1]].T
    return ResponseKernels(free=free, forced=forced)
