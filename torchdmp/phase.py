"""Canonical system and basis functions of a DMP (paper Fig. 3, Eq. 2–4).

The phase decays exponentially, Eq. 4 with the temporal scaling τ:

    τ ṡ = −α_s s,  s(0) = 1   ⇒   s(t) = exp(−α_s t / τ).

Gaussian kernels in phase (Eq. 3) and the normalised basis of Eq. 2:

    w_j(s) = exp(−½ h_j (s − c_j)²),     [g_t]_j = w_j(s) s / Σ_k w_k(s) · (g − x₀).

The centres c_j are the phase at times evenly spaced over the movement, and the widths come
from the spacing of neighbouring centres, h_j = 1 / (0.55 Δc_j)², as in the reference
implementations of the paper's lab.
"""

from __future__ import annotations

import math

import torch


def default_alpha_phase(final_phase: float = 0.01) -> float:
    """α_s such that the phase has decayed to ``final_phase`` at t = τ: α_s = −ln s(τ)."""
    return -math.log(final_phase)


def phase(time: torch.Tensor, alpha_phase: float, tau: float) -> torch.Tensor:
    """Closed-form solution of Eq. 4: s(t) = exp(−α_s t / τ). Shape follows ``time``."""
    return torch.exp(-alpha_phase * time / tau)


def centres_and_widths(
    n_basis: int, alpha_phase: float, duration: float, tau: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Kernel centres c_j (in phase) and widths h_j of Eq. 3, both of shape (n_basis,), float64.

    Centres lie at the phase of times evenly spaced over [0, duration]; the width of each
    kernel is h_j = 1 / (0.55 Δc_j)², with Δc_j the distance to the next centre (the last
    kernel reuses its predecessor's spacing). A single kernel sits at s = 1 and is wide
    enough to cover the phase range.
    """
    times = torch.linspace(0.0, duration, n_basis, dtype=torch.float64)
    centres = phase(times, alpha_phase, tau)
    if n_basis == 1:
        spacing = 1.0 - phase(torch.tensor(duration, dtype=torch.float64), alpha_phase, tau)
        widths = (1.0 / (0.55 * spacing) ** 2).reshape(1)
        return centres, widths
    spacing = (centres[1:] - centres[:-1]).abs()
    spacing = torch.cat([spacing, spacing[-1:]])
    widths = 1.0 / (0.55 * spacing) ** 2
    return centres, widths


def kernels(s: torch.Tensor, centres: torch.Tensor, widths: torch.Tensor) -> torch.Tensor:
    """Gaussian kernel activations w_j(s) of Eq. 3. ``s`` (T,) → (T, n_basis)."""
    return torch.exp(-0.5 * widths * (s[:, None] - centres) ** 2)


def normalised_basis(s: torch.Tensor, activations: torch.Tensor) -> torch.Tensor:
    """Basis of Eq. 2 without the amplitude factor: w_j(s) s / Σ_k w_k(s). (T, n_basis)."""
    return activations * (s / activations.sum(-1))[:, None]
