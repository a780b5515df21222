"""The PI² update rules as pure functions (paper Fig. 5, Eq. 7–16 and 20–23).

Shapes: K roll-outs, T time steps of one primitive, D dimensions, B basis functions.
Every function is batched over roll-outs and time; none loops over them in Python.
"""

from __future__ import annotations

import torch


def reverse_cumsum(x: torch.Tensor) -> torch.Tensor:
    """Σ_{j ≥ i} x_j along the last dimension."""
    return x.flip(-1).cumsum(-1).flip(-1)


def projected_noise_coefficients(noise: torch.Tensor, activations: torch.Tensor) -> torch.Tensor:
    """a_{k,d,t} = (w_tᵀ ε_k,d) / (w_tᵀ w_t): (K, D, B), (T, B) → (K, D, T).

    M_t ε = a_t w_t is the projection of Eq. 8 for R = r I. The scalar factor s/Σw (T,) and
    the amplitude (g − x₀) of the basis g_t cancel in M_t, so the kernel activations w_t can
    stand in for g_t. Computed as one matrix product over all roll-outs and dimensions.
    Where no kernel is active (w_t = 0: the settling phase after the forcing has vanished,
    where θ has no effect) M_t = 0 and so a_t = 0.
    """
    k, d, b = noise.shape
    norm = (activations * activations).sum(-1)  # (T,)
    inverse = torch.where(norm > 0, 1.0 / norm.clamp_min(torch.finfo(norm.dtype).tiny), 0.0)
    flat = noise.reshape(k * d, b) @ (activations * inverse[:, None]).T  # (K·D, T)
    return flat.reshape(k, d, -1)


def control_cost(
    theta: torch.Tensor,
    noise: torch.Tensor,
    activations: torch.Tensor,
    r: float,
    coefficients: torch.Tensor | None = None,
) -> torch.Tensor:
    """Immediate control cost ½ (θ + M_t ε_k)ᵀ R (θ + M_t ε_k) of Eq. 7, summed over dims: (K, T).

    With R = r I and M_t ε = a_t w_t (M symmetric idempotent):
    |θ + M_t ε|² = |θ|² + 2 a_t (θᵀw_t) + a_t² |w_t|². ``coefficients`` are the a of
    :func:`projected_noise_coefficients`, if already computed.
    """
    norm = (activations * activations).sum(-1)  # (T,)
    a = projected_noise_coefficients(noise, activations) if coefficients is None else coefficients
    theta_w = theta @ activations.T  # (D, T)
    cross = (a * theta_w).sum(1)  # (K, T)
    sq = (theta * theta).sum() + 2.0 * cross + (a * a).sum(1) * norm
    return 0.5 * r * sq


def cost_to_go(
    immediate: torch.Tensor, terminal: torch.Tensor, control: torch.Tensor | None
) -> torch.Tensor:
    """S(τ_i,k) of Eq. 7: (K, T) immediate, (K,) terminal, (K, T) control → (K, T).

    S_i = φ + Σ_{j=i}^{N−1} r_j + Σ_{j=i+1}^{N−1} ctrl_j (the control sum starts at i + 1, as in
    the paper).
    """
    s = reverse_cumsum(immediate) + terminal[:, None]
    if control is not None:
        s = s + reverse_cumsum(control) - control
    return s


def eliteness_weights(
    costs: torch.Tensor, eliteness: float, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """Probabilities of Eq. 9 over roll-outs (dim 0), with λ set by eliteness h.

    P_k = exp(−h (S_k − min S) / (max S − min S)) / Σ_l (…); the range is floored at 1e-10,
    so equal costs give equal weights. Roll-outs with ``valid[k] = False`` get weight 0 and do
    not enter min and max. ``costs`` (K, …) → (K, …).

    The differences are taken of halved costs, (S/2 − min/2) / (max/2 − min/2), which is the
    same number bit for bit (halving is exact) but cannot overflow for finite costs of
    opposite signs near the largest float; where h (S − min) would overflow, the ratio is
    taken first.
    """
    if valid is None:
        valid = torch.ones(costs.shape[0], dtype=torch.bool, device=costs.device)
    mask = valid.reshape(-1, *([1] * (costs.dim() - 1)))
    big = torch.finfo(costs.dtype).max
    lo = torch.where(mask, costs, big).amin(0)
    hi = torch.where(mask, costs, -big).amax(0)
    half_span = (0.5 * hi - 0.5 * lo).clamp_min(0.5 * 1e-10)
    half_diff = 0.5 * costs - 0.5 * lo
    z = -eliteness * half_diff / half_span
    # h · (S − min) itself may overflow near the largest float: divide first there
    z = torch.where(torch.isfinite(z), z, -eliteness * (half_diff / half_span))
    z = torch.where(mask, z, -torch.inf)
    return torch.softmax(z, dim=0)


def shape_update(
    weights: torch.Tensor,
    noise: torch.Tensor,
    activations: torch.Tensor,
    coefficients: torch.Tensor | None = None,
) -> torch.Tensor:
    """δθ of Eq. 10–11: (K, T) weights, (K, D, B) noise, (T, B) activations → (D, B).

    δθ_t = Σ_k P_t,k M_t ε_k (Eq. 10); [δθ]_j = Σ_i (N − i) w_j,i [δθ_i]_j / Σ_i (N − i) w_j,i
    (Eq. 11). With M_t ε = a_t w_t, [δθ_i]_{d,j} = c_{i,d} w_{i,j} with c_{i,d} = Σ_k P_i,k a_k,i,d.
    ``coefficients`` are the a of :func:`projected_noise_coefficients`, if already computed.
    """
    n = activations.shape[0]
    a = projected_noise_coefficients(noise, activations) if coefficients is None else coefficients
    coeff = (weights[:, None, :] * a).sum(0)  # (D, T)
    time_weight = torch.arange(n, 0, -1, dtype=activations.dtype, device=activations.device)
    w = time_weight[:, None] * activations  # (T, B): (N − i) w_j,i
    return coeff @ (w * activations) / w.sum(0)


def goal_update(weights: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """δg = Σ_k P_k ε^g_k (Eq. 15 / 22): (K,) weights, (K, D) noise → (D,)."""
    return weights @ noise


def subsequent_costs(total_costs: torch.Tensor) -> torch.Tensor:
    """S_d,k = Σ_{m=d}^{D} S(τ_0,m,k) of Eq. 20: (K, D) per-primitive totals → (K, D)."""
    return reverse_cumsum(total_costs)


def effective_sample_size(weights: torch.Tensor) -> torch.Tensor:
    """1 / Σ_k P_k², between 1 (one roll-out dominates) and K (uniform). (K, …) → (…)."""
    return 1.0 / (weights * weights).sum(0)
