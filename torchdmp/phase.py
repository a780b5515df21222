"""Canonical system and basis functions of a DMP (paper Fig. 3, Eq. 2–4).

The phase decays exponentially, Eq. 4 with the temporal scaling τ:

    τ ṡ = −α_s s,  s(0) = 1   ⇒   s(t) = exp(−α_s t / τ).

Gaussian kernels in phase (Eq. 3) and the normalised basis of Eq. 2:

    w_j(s) = exp(−½ h_j (s − c_j)²),     [g_t]_j = w_j(s) s / Σ_k w_k(s) · (g − x₀).

The centres c_j are the phase at times evenly spaced over the movement, and the widths come
from the spacing of neighbouring centres, h_j = 1 / (0.55 Δc_j)², as in the reference
implementations of the paper's lab.

End of the forcing term. Eq. 2's factor s makes the forcing decay with the phase, but it
does not vanish: at the end of the movement s(T) = 0.01 still weights it by 1 %, and the phase
decays with the time constant τ/α_s = 0.22 τ, three times slower than the spring–damper
settles (1/ω = 2τ/α = 0.08 τ). A primitive therefore ends away from its goal and still moving
(up to 9 cm and 0.7 m/s for θ ~ N(0, 2²) with κ = αβ). With ``forcing_end="vanish"`` the
factor s is replaced by the gate

    γ(s) = (s − s_T) / (1 − s_T)  for s > s_T,   0 afterwards,   s_T = s(T),

which equals 1 at the start like s, stays within s_T of s (1 % of the initial weight), and
reaches exactly zero at the end of the movement, continuously (so ẍ is continuous). After
that only the critically damped spring acts and the remaining gap decays as
(1 + ωt) e^{−ωt}; see :class:`torchdmp.DMP`'s ``settling_time``.
"""

from __future__ import annotations

import math

import torch

from torchdmp import reproducible


def default_alpha_phase(final_phase: float = 0.01) -> float:
    """α_s such that the phase has decayed to ``final_phase`` at t = τ: α_s = −ln s(τ)."""
    return -math.log(final_phase)


def phase(time: torch.Tensor, alpha_phase: float, tau: float) -> torch.Tensor:
    """Closed-form solution of Eq. 4: s(t) = exp(−α_s t / τ). Shape follows ``time``."""
    return reproducible.exp(-alpha_phase * time / tau)


def centres_and_widths(
    n_basis: int, alpha_phase: float, duration: float, tau: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Kernel centres c_j (in phase) and widths h_j of Eq. 3, both of shape (n_basis,), float64.

    Centres lie at the phase of times evenly spaced over [0, duration]; the width of each
    kernel is h_j = 1 / (0.55 Δc_j)², with Δc_j the distance to the next centre (the last
    kernel reuses its predecessor's spacing). A single kernel sits at s = 1 and is wide
    enough to cover the phase range.
    """
    times = torch.arange(n_basis, dtype=torch.float64) * (duration / max(n_basis - 1, 1))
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
    return reproducible.exp(-0.5 * widths * (s[:, None] - centres) ** 2)


def forcing_gate(s: torch.Tensor, final_phase: float) -> torch.Tensor:
    """γ(s) = (s − s_T) / (1 − s_T) for s > s_T, else 0: Eq. 2's factor s shifted so that the
    forcing term vanishes at the end of the movement, where s = s_T. Shape follows ``s``."""
    return ((s - final_phase) / (1.0 - final_phase)).clamp_min(0.0)


def normalised_basis(
    s: torch.Tensor, activations: torch.Tensor, gate: torch.Tensor | None = None
) -> torch.Tensor:
    """Basis of Eq. 2 without the amplitude factor: w_j(s) s / Σ_k w_k(s), (T, n_basis).

    With ``gate`` (T,), the factor s is replaced by it (see :func:`forcing_gate`).
    """
    factor = s if gate is None else gate
    return activations * (factor / reproducible.fsum(activations, -1))[:, None]
