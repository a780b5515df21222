"""A 3-primitive via-point task, in the style of the paper's (section IV, Eq. 17–19): ours.

Three 2-D DMPs of 1 s in sequence, start x₀ → g₁ → g₂ → end, with the subgoals g₁ and g₂
learned and the end fixed. Cost per primitive d and sample, as Eq. 17:

    J = Σ_d Σ_i (10³ δ(t_i − t_d) |x_i − v_d| + |ẋ_i|² + ½ θ_dᵀ R θ_d),   R = 10⁻⁶ I.

The points (ours) are chosen so that the sequence, not each primitive alone, sets the
subgoals, which is what the hierarchical update of Eq. 20–23 is for:

* x₀ = (0, 0), g₁ = (0.35, 0.05), g₂ = (0.65, −0.05), end = (1, 0): a nearly straight
  initial path along the x-axis (minimum-jerk segments, as the paper's initial policy).
* v₁ = (0.25, 0.25) at t = 0.7 s of DMP 1: late in DMP 1, as in the paper, so θ₁ alone can
  reach it.
* v₂ = (0.45, 0.30) at t = 0.3 s of DMP 2 and v₃ = (0.75, −0.25) at t = 0.3 s of DMP 3:
  *early* in their primitives, 0.3 s after the subgoal where the primitive starts at rest.
  A primitive can hardly move far within 0.3 s (the velocity cost), so the cheap solution
  moves the preceding subgoal toward the next via-point: g₁ up toward v₂, g₂ down toward
  v₃. The cost of moving g_d falls in DMP d + 1 (and, through its start, in d + 2), which
  the local goal cost of Eq. 14 (greedy) cannot see; v₂ above and v₃ below the axis make
  g₂'s best place a trade-off between DMP 2's late path and DMP 3's early one.
* 10³ and |ẋ|² as in the paper, and σ^θ = 1, σ^g = 0.02, γ = 0.95, K = 8, 40 updates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchdmp import DMP, DMPSequence, SequenceRollout
from torchdmp import reproducible as rp
from torchdmp.exceptions import InvalidArgumentError
from torchdmp.pi2_updates import control_cost
from torchdmp.tasks.runner import ConfigMixin
from torchdmp.tasks.viapoint import minimum_jerk


@dataclass
class Viapoint3Config(ConfigMixin):
    """Every setting of the 3-primitive via-point task (see the module docstring).

    Attributes:
        viapoints, via_times: (x, y) via-point of each DMP and its time (s from the DMP's
            start).
        start, subgoals, end: x₀, the initial g₁ and g₂, and the (fixed) end point.
        duration, dt, n_basis, forcing_gain: of each DMP (κ = αβ: dimensionless θ).
        n_rollouts, n_updates, sigma_shape, sigma_goal, decay, eliteness, control_cost:
            learning settings (the paper's via-point values).
        viapoint_weight, velocity_weight: the 10³ and the weight of |ẋ|² of Eq. 17.
    """

    viapoints: tuple[tuple[float, float], ...] = ((0.25, 0.25), (0.45, 0.30), (0.75, -0.25))
    via_times: tuple[float, ...] = (0.7, 0.3, 0.3)
    start: tuple[float, float] = (0.0, 0.0)
    subgoals: tuple[tuple[float, float], ...] = ((0.35, 0.05), (0.65, -0.05))
    end: tuple[float, float] = (1.0, 0.0)
    duration: float = 1.0
    dt: float = 0.01
    n_basis: int = 10
    forcing_gain: float = 25.0 * 6.25
    n_rollouts: int = 8
    n_updates: int = 40
    sigma_shape: float = 1.0
    sigma_goal: float = 0.02
    decay: float = 0.95
    eliteness: float = 10.0
    control_cost: float = 1e-6
    viapoint_weight: float = 1e3
    velocity_weight: float = 1.0

    def __post_init__(self) -> None:
        if len(self.viapoints) != 3 or len(self.via_times) != 3 or len(self.subgoals) != 2:
            raise InvalidArgumentError(
                "viapoints and via_times need one entry per DMP (3), subgoals two"
            )
        n = round(self.duration / self.dt)
        for d, t in enumerate(self.via_times):
            if not 0.0 <= t <= (n - 1) * self.dt + 1e-12:
                raise InvalidArgumentError(f"via_times[{d}] = {t} lies outside DMP {d + 1}")
        for v in (*self.viapoints, *self.subgoals, self.start, self.end):
            if len(v) != 2 or not all(math.isfinite(float(c)) for c in v):
                raise InvalidArgumentError(f"points must be finite (x, y) pairs, got {v!r}")
        if self.n_rollouts < 2 or self.n_updates < 0:
            raise InvalidArgumentError("n_rollouts must be >= 2 and n_updates >= 0")


def make_sequence(config: Viapoint3Config, dtype: torch.dtype = torch.float64) -> DMPSequence:
    """Initial policy: three DMPs imitating minimum-jerk lines x₀ → g₁ → g₂ → end."""
    pts = [config.start, *config.subgoals, config.end]
    points = [torch.tensor(p, dtype=dtype) for p in pts]
    dmps = []
    for d in range(3):
        dmp = DMP(
            2,
            config.n_basis,
            duration=config.duration,
            dt=config.dt,
            forcing_gain=config.forcing_gain,
            dtype=dtype,
        )
        dmp.imitate(
            minimum_jerk(points[d], points[d + 1], dmp.time, config.duration), goal=points[d + 1]
        )
        dmps.append(dmp)
    return DMPSequence(dmps)


def pi2_groups(sequence: DMPSequence, config: Viapoint3Config) -> list[dict]:
    """θ of all three DMPs, g₁ and g₂ (the end stays fixed)."""
    groups = sequence.pi2_groups(config.sigma_shape, [config.sigma_goal, config.sigma_goal, 0.0])
    for g in groups:
        g["control_cost"] = config.control_cost
    return groups


def immediate_costs(rollout: SequenceRollout, config: Viapoint3Config) -> torch.Tensor:
    """Via-point and velocity costs per primitive and sample, (*batch, 3, T); differentiable.

    r_t = w_via |x_(t_via) - p_via| δ_(t, t_via) + w_vel |ẋ_t|², norms and sums in the fixed
    order of :mod:`torchdmp.reproducible` (the same bits in any batch, on any CPU)."""
    out = []
    for d, prim in enumerate(rollout.primitives):
        x = prim.positions  # (*batch, T, 2)
        target = torch.tensor(config.viapoints[d], dtype=x.dtype, device=x.device)
        i = round(config.via_times[d] / config.dt)
        via = torch.zeros(x.shape[:-1], dtype=x.dtype, device=x.device)  # (*batch, T)
        via[..., i] = config.viapoint_weight * rp.norm(x[..., i, :] - target, dim=-1)
        speed2 = rp.dot(prim.velocities, prim.velocities, dim=-1)  # (*batch, T) |ẋ|²
        out.append(via + config.velocity_weight * speed2)
    return torch.stack(out, -2)


def total_cost(sequence: DMPSequence, config: Viapoint3Config) -> torch.Tensor:
    """Noise-free total J (a scalar, differentiable in θ and g), control cost included."""
    rollout = sequence()
    total = rp.fsum(immediate_costs(rollout, config).reshape(-1))  # in a fixed order
    for prim, out in zip(sequence.primitives, rollout.primitives, strict=True):
        zero = torch.zeros(1, *prim.theta.shape, dtype=prim.theta.dtype)
        control = control_cost(prim.theta, zero, out.activations, config.control_cost)
        total = total + rp.fsum(control.reshape(-1))
    return total


class Viapoint3Task:
    """The 3-primitive via-point task as a :class:`~torchdmp.tasks.runner.LearningTask`."""

    evaluate_in_batch = False

    def __init__(self, config: Viapoint3Config) -> None:
        self.config = config

    def make_sequence(self) -> DMPSequence:
        return make_sequence(self.config)

    def hparams(self) -> dict:
        return self.config.to_dict()

    def pi2_groups(self, sequence: DMPSequence) -> list[dict]:
        return pi2_groups(sequence, self.config)

    def rollout_costs(self, sequence: DMPSequence) -> tuple[torch.Tensor, None]:
        with torch.no_grad():
            return immediate_costs(sequence(), self.config), None

    def evaluate(self, sequence: DMPSequence) -> dict[str, float]:
        with torch.no_grad():
            metrics = {"total": float(total_cost(sequence, self.config))}
        for d in range(2):
            for axis, value in zip("xy", sequence[d].goal.tolist(), strict=True):
                metrics[f"subgoal{d + 1}_{axis}"] = value
        return metrics

    def figure(self, sequence: DMPSequence, title: str):
        return None
