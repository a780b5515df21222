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
product with precomputed responses; with a coupling term it is evaluated step by step. Both
give the same numbers for the same inputs.

The forcing term of a DMP is f = B θ (times a constant amplitude), with the basis B (T, n_basis)
fixed, so the forced response is (response of the recurrence to each column of B) θ. Those
responses, (2, T, n_basis), and the free responses Φ^i, (T, 2, 2), are computed in O(T) memory
and O(T log T) time by :func:`forced_response` and :func:`state_powers` (recursive doubling:
only non-negative powers of the stable Φ appear, so nothing grows). :func:`response_kernels`
builds the full (2, T, T) kernels instead; it needs O(T²) memory and is kept as an
independent reference for small T.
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
    m = [[0.0] * 4 for _ in range(4)]
    m[0][1] = dt / tau
    m[1][0] = -alpha * beta * dt / tau
    m[1][1] = -alpha * dt / tau
    m[1][2] = dt / tau
    m[2][3] = dt
    e = torch.tensor(matrix_exp(m), dtype=torch.float64)
    phi, ga, gb = e[:2, :2], e[:2, 2], e[:2, 3]
    return StepMatrices(phi=phi, g0=ga - gb / dt, g1=gb / dt, gc=ga)


def _matmul_lists(a: list[list[float]], b: list[list[float]]) -> list[list[float]]:
    n = len(a)
    return [[sum_fixed([a[i][k] * b[k][j] for k in range(n)]) for j in range(n)] for i in range(n)]


def sum_fixed(terms: list[float]) -> float:
    """Σ terms left to right in Python floats (IEEE double, no fused operations)."""
    total = 0.0
    for t in terms:
        total += t
    return total


def matrix_exp(m: list[list[float]]) -> list[list[float]]:
    """exp(M) of a small square matrix in Python floats: the same bits on every machine.

    Scaling and squaring: M / 2^s with ‖M‖_∞ / 2^s ≤ 1/2, its Taylor series to degree 18
    (remainder below 2⁻⁶⁰ relative), squared s times. Every operation is one IEEE double
    operation in a fixed order (torch.linalg.matrix_exp goes through MKL's matrix products,
    whose rounding depends on the CPU).
    """
    n = len(m)
    size = max(sum_fixed([abs(v) for v in row]) for row in m)
    squarings = 0
    while size > 0.5:
        size *= 0.5
        squarings += 1
    scale = 0.5**squarings
    a = [[v * scale for v in row] for row in m]
    result = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    term = [row[:] for row in result]
    for k in range(1, 19):
        term = [[v / k for v in row] for row in _matmul_lists(term, a)]
        result = [[result[i][j] + term[i][j] for j in range(n)] for i in range(n)]
    for _ in range(squarings):
        result = _matmul_lists(result, result)
    return result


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


# Once Φ^L is this small, Φ^{L+m} u adds nothing a float64 sum could register (and products
# with such factors would be subnormal, which is slow on CPUs): the doubling stops there.
_NEGLIGIBLE_POWER = 1e-250


def state_powers(steps: StepMatrices, n_samples: int) -> torch.Tensor:
    """Φ^i for i = 0 … n_samples − 1, (T, 2, 2) float64, by doubling: log₂ T batched products."""
    powers = torch.eye(2, dtype=torch.float64).expand(n_samples, 2, 2).clone()
    square = steps.phi.clone()  # Φ^L
    length = 1
    while length < n_samples:
        end = min(2 * length, n_samples)
        powers[length:end] = _times_2x2(square, powers[: end - length])
        square = _times_2x2(square, square)
        length *= 2
    return powers


def _times_2x2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a @ b for a (2, 2) and b (*batch, 2, n), written out: each entry a₀ b₀ + a₁ b₁ in that
    order, the same bits on every CPU (a BLAS product's rounding depends on the CPU)."""
    rows = [a[r, 0] * b[..., 0, :] + a[r, 1] * b[..., 1, :] for r in range(2)]
    return torch.stack(rows, -2)


def forced_response(steps: StepMatrices, forcing: torch.Tensor) -> torch.Tensor:
    """Response z_i = [y_i, v_i] of the recurrence, from z₀ = 0, to each column of ``forcing``.

    ``forcing`` (T, n) holds n forcing signals on the time grid; returns (2, T, n) float64, the
    same as ``response_kernels(steps, T).forced @ forcing`` in O(T n) memory. With
    u_m = Γ₀ f_m + Γ₁ f_{m+1}, z_i = Σ_{m<i} Φ^{i−1−m} u_m; recursive doubling keeps in S_i the
    sum over the last L terms and doubles L with S_i ← S_i + Φ^L S_{i−L}, so only Φ^L with
    L ≥ 0 appear (|Φ^L| decays: no cancellation of large terms, unlike a cumulative sum of
    Φ^{−m}).
    """
    f = forcing.to(torch.float64)
    n_samples, width = f.shape
    g0, g1 = steps.g0.tolist(), steps.g1.tolist()
    z = torch.zeros(2, n_samples, width, dtype=torch.float64)
    for r in range(2):  # S_i = u_{i−1}: the window of length 1
        z[r, 1:] = g0[r] * f[:-1] + g1[r] * f[1:]
    square = steps.phi.clone()
    length = 1
    while length < n_samples and float(square.abs().max()) > _NEGLIGIBLE_POWER:
        # one (2, 2) @ (2, (T − L)·n) product; the right side is complete before the add
        z[:, length:] += _times_2x2(square, z[:, :-length].reshape(2, -1)).view(2, -1, width)
        square = _times_2x2(square, square)
        length *= 2
    return z
