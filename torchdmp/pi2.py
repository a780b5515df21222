"""PI² (Policy Improvement with Path Integrals) as a ``torch.optim.Optimizer``."""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch.optim import Optimizer

from torchdmp import _checks
from torchdmp import pi2_updates as upd
from torchdmp.exceptions import (
    ExplorationError,
    InvalidArgumentError,
    NonFiniteError,
    TorchDMPWarning,
)

Strategy = Literal["shape", "goal", "greedy", "hierarchical"]

#: strategy → (explore shape, explore goals, which cost weights the goal of primitive d)
STRATEGIES: dict[str, tuple[bool, bool, str]] = {
    "shape": (True, False, "local"),
    "goal": (False, True, "local"),
    "greedy": (True, True, "local"),
    "hierarchical": (True, True, "subsequent"),
}

#: PI2.step takes the fast path of Eq. 9 (upd.eliteness_weights_fast, upd.shape_update_fast)
#: when every cost-to-go is within ±FAST_PATH_BOUND (all finite); otherwise the general one
FAST_PATH_BOUND = 1e300

#: keys a PI2 parameter group may hold
GROUP_KEYS = ("params", "role", "primitive", "sigma", "activations", "decay", "control_cost")


def _compute_dtype(dtype: torch.dtype) -> torch.dtype:
    """dtype of the large products of a step: the model's, at least float32."""
    return torch.promote_types(dtype, torch.float32)


def _normalised(e: torch.Tensor) -> torch.Tensor:
    """P = e / Σ_k e over roll-outs (dim 0)."""
    return e / e.sum(0)


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _fmt_sigma(sigma: torch.Tensor) -> str:
    values = sigma.tolist()
    if len(set(values)) == 1:
        return _fmt(values[0])
    return "[" + ", ".join(_fmt(v) for v in values) + "]"


@dataclass(frozen=True, repr=False)
class PI2Result:
    """What one :meth:`PI2.step` saw and did.

    Attributes:
        costs: (K, D) cost of each roll-out and primitive, S(τ_0,d,k) including control cost.
        total_costs: (K,) cost of each roll-out over the whole sequence.
        weights: (K, D) probabilities P(τ_0,d,k) of Eq. 9 at t = 0 per primitive.
        goal_weights: (K, D) probabilities used for the goal of each primitive (Eq. 14 or 21).
        effective_sample_size: (D,) 1/Σ_k P², of the t = 0 weights.
        n_invalid: roll-outs with a non-finite cost, or whose cost-to-go overflows (given
            weight 0).
        sigma: exploration standard deviation of each parameter group during this sample.
        skipped: True when fewer than ``min_valid`` roll-outs had a finite cost, so no update
            was made (parameters, σ and the update counter unchanged); the weights are those
            the update would have used.
    """

    costs: torch.Tensor
    total_costs: torch.Tensor
    weights: torch.Tensor
    goal_weights: torch.Tensor
    effective_sample_size: torch.Tensor
    n_invalid: int
    sigma: tuple[torch.Tensor, ...]
    skipped: bool = False

    def __repr__(self) -> str:
        k, d = self.costs.shape
        finite = self.total_costs[torch.isfinite(self.total_costs)]
        if finite.numel():
            costs = (
                f"min {_fmt(finite.min().item())}, mean {_fmt(finite.mean().item())}, "
                f"max {_fmt(finite.max().item())}"
            )
        else:
            costs = "none finite"
        ess = ", ".join(_fmt(v) for v in self.effective_sample_size.tolist())
        return (
            f"PI2Result(K={k}, D={d}, total_costs: {costs}, n_invalid={self.n_invalid}, "
            f"effective_sample_size=[{ess}], skipped={self.skipped})"
        )


class PI2(Optimizer):
    r"""Per-time-step PI² for DMPs and sequences of DMPs, with goal and subgoal learning.

    .. code-block:: text

        input: θ_d, g_d (primitive d = 1 … D), K, σ^θ, σ^g, γ, h, R = r I, strategy
        for u = 0, 1, …
            sample  ε^θ_{d,k} ~ N(0, (σ^θ γ^u)²)  (held constant over the roll-out)
                    ε^g_{d,k} ~ N(0, (σ^g γ^u)²)
            roll out θ_d + ε^θ_{d,k}, g_d + ε^g_{d,k}   →  costs r_{d,i,k}, φ_{d,k}
            S_{d,i,k} = φ + Σ_{j≥i} r_j + ½ Σ_{j>i} (θ + M_j ε)ᵀ R (θ + M_j ε)          (7)
            M_i = R⁻¹ w_i w_iᵀ / (w_iᵀ R⁻¹ w_i)                                        (8)
            P_{d,i,k} = softmax_k(−h (S − min_k S) / (max_k S − min_k S))             (9)
            δθ_{d,i} = Σ_k P_{d,i,k} M_i ε^θ_{d,k}                                     (10)
            [δθ_d]_j = Σ_i (N − i) w_{j,i} [δθ_{d,i}]_j / Σ_i (N − i) w_{j,i}          (11)
            greedy/goal:  P^g_{d,k} = P_{d,0,k}                                        (14)
            hierarchical: P^g_{d,k} = softmax_k(−h norm(Σ_{m≥d} S_{m,0,k}))            (20, 21)
            δg_d = Σ_k P^g_{d,k} ε^g_{d,k}                                             (15, 22)
            θ_d ← θ_d + δθ_d,  g_d ← g_d + δg_d                                        (12, 16, 23)

    ``strategy`` selects what is explored and learned: ``"shape"`` (θ only), ``"goal"``
    (g only, local costs, section IV-A), ``"greedy"`` (θ and g on the cost of their own
    primitive) or ``"hierarchical"`` (θ on the cost-to-go within its primitive, g_d on the
    cost of primitives d … D, section IV-B).

    **σ is a standard deviation**, decayed as σ_u = σ γ^u (the paper's Σ = 1.0 γ^u read as
    the decaying standard deviation, as in the lab's C++ loop); the variance is σ_u².

    **Loop.** Roll-outs are the user's code (a DMP, a simulator, a robot), so PI² uses an
    exploration context rather than a closure: inside ``with opt.explore():`` every
    parameter temporarily holds its K noisy copies, shape (K, *param.shape), so the unchanged
    model rolls out all K at once; :meth:`step` then takes the costs of exactly that sample.
    Costs are data, not a loss to differentiate, and a step without a sample is an error.

    **Cost contract.** ``immediate``: a (K, D, T) tensor, or a sequence of D tensors
    (K, T_d) (primitives may differ in length); for one primitive also (K, T). ``terminal``:
    (K, D), or (K,) for one primitive, or None (zero). T_d must equal the number of samples
    of primitive d. Do not add the control cost of θ: PI² adds it (Eq. 7) from the group's
    ``control_cost`` r. Costs may be of any floating dtype; they are used in float64.

    **Non-finite costs.** A roll-out with any NaN or inf cost gets weight zero in every
    update (it counts as worse than all finite ones), and so does one whose finite costs
    overflow float64 when summed into the cost-to-go S; if no roll-out is finite,
    :class:`~torchdmp.exceptions.NonFiniteError` is raised and nothing changes. A step
    whose update would make a parameter non-finite raises the same error, parameters intact.

    **Too few valid roll-outs.** With fewer than ``min_valid`` finite roll-outs (but at
    least one), the weights would put everything on one or two noisy samples (with one
    valid roll-out, its raw noise would become the update). The step is then *skipped*:
    parameters unchanged, a :class:`~torchdmp.exceptions.TorchDMPWarning`, and
    ``PI2Result.skipped`` is True. A skipped step consumes its sample but is not an update:
    :attr:`updates` (the u of σ γ^u) does not advance, so the next sample explores with the
    same σ; :attr:`skipped_steps` counts them. ``min_valid=1`` keeps every step.

    **Saved states.** :meth:`load_state_dict` restores the update counter, the random
    generator and each group's ``sigma``, ``decay`` and ``control_cost`` (the latter as
    ``torch.optim`` restores hyper-parameters). The optimizer-wide settings K,
    ``strategy``, ``eliteness`` and ``min_valid`` are *not* overridden by a saved state:
    they must equal the constructor's, otherwise the load fails, naming each difference.

    Args:
        params: parameter groups, best made by :meth:`DMP.pi2_groups` or
            :meth:`DMPSequence.pi2_groups`. Each group holds one parameter and the keys
            ``role`` (``"shape"`` or ``"goal"``), ``primitive`` (index d), ``sigma``
            (standard deviation: a number or one per dimension), and for shape groups
            ``activations`` (T_d, B), the kernel activations w of the primitive's roll-out.
            Optional per group: ``decay`` γ and ``control_cost`` r.
        n_rollouts: K, roll-outs per update (at least 2).
        strategy: ``"shape"``, ``"goal"``, ``"greedy"`` or ``"hierarchical"``.
        decay: default γ, σ_u = σ γ^u.
        eliteness: h of Eq. 9's normalisation (default 10).
        control_cost: default r of R = r I.
        seed: seed of the optimizer's own random generator, an integer in [0, 2⁶⁴)
            (default: drawn from torch).
        min_valid: fewest roll-outs with a finite cost for an update to be made (default 2,
            at most K); below it the step is skipped (see above).

    Example: two 2-D DMPs in sequence learn to pass (0.5, 0.8) at the end of the first; the
    subgoal g₁ is learned, the final goal stays fixed.

        >>> import torch
        >>> from torchdmp import DMP, PI2, DMPSequence
        >>> seq = DMPSequence([
        ...     DMP(2, 5, duration=0.5, start=[0.0, 0.0], goal=[0.5, 0.5]),
        ...     DMP(2, 5, duration=0.5, start=[0.5, 0.5], goal=[1.0, 1.0]),
        ... ])
        >>> opt = PI2(seq.pi2_groups(sigma_shape=1.0, sigma_goal=[0.05, 0.0]),
        ...           n_rollouts=8, strategy="hierarchical", decay=0.95, seed=0)
        >>> target = torch.tensor([0.5, 0.8])
        >>> def task_cost(rollout):  # (K, D = 2, T) immediate costs
        ...     acc = torch.stack([(p.accelerations ** 2).sum(-1) for p in rollout.primitives], 1)
        ...     cost = 1e-4 * acc
        ...     cost[:, 0, -1] += 100 * (rollout[0].positions[:, -1] - target).norm(dim=-1)
        ...     return cost
        >>> for update in range(30):
        ...     with opt.explore():
        ...         rollout = seq()                  # K = 8 noisy roll-outs in one call
        ...     result = opt.step(task_cost(rollout))
        >>> opt.updates
        30
        >>> bool((seq[0].goal.detach() - target).norm() < 0.2)
        True
    """

    def __init__(
        self,
        params: Iterable[torch.Tensor] | Iterable[dict[str, Any]],
        n_rollouts: int = 8,
        *,
        strategy: Strategy = "hierarchical",
        decay: float = 1.0,
        eliteness: float = 10.0,
        control_cost: float = 0.0,
        seed: int | None = None,
        min_valid: int = 2,
    ) -> None:
        self.n_rollouts = _checks.positive_int("n_rollouts", n_rollouts, minimum=2)
        if not isinstance(strategy, str) or strategy not in STRATEGIES:
            raise InvalidArgumentError(
                f"strategy must be one of {sorted(STRATEGIES)}, got {strategy!r}"
            )
        self.strategy: Strategy = strategy
        self.eliteness = _checks.positive_float("eliteness", eliteness)
        self.min_valid = _checks.positive_int("min_valid", min_valid)
        if self.min_valid > self.n_rollouts:
            raise InvalidArgumentError(
                f"min_valid must be at most n_rollouts ({self.n_rollouts}), got {min_valid!r}"
            )
        defaults = {
            "decay": _checks.unit_interval("decay", decay),
            "control_cost": _checks.nonnegative_float("control_cost", control_cost),
        }
        seed = _checks.seed("seed", seed)
        self._generator = torch.Generator()
        self._generator.manual_seed(torch.seed() if seed is None else seed)
        self._updates = 0
        self._skipped = 0
        self._pending: list[torch.Tensor] | None = None
        self._pending_sigma: tuple[torch.Tensor, ...] = ()  # σ γ^u of the pending sample
        self._exploring = False
        # per shape group: (activations, their version, dtype, time-reversed ShapeBasis)
        self._bases: dict[int, tuple[torch.Tensor, int, torch.dtype, upd.ShapeBasis]] = {}
        super().__init__(self._group_list(params), defaults)
        self._check_group_set()

    @staticmethod
    def _group_list(params: Any) -> list:
        """``params`` as a non-empty list (of groups or tensors), with a clear error."""
        if isinstance(params, torch.Tensor | Mapping | str) or not isinstance(params, Iterable):
            raise InvalidArgumentError(
                "params must be a list of parameter groups (dicts, e.g. from "
                f"DMP.pi2_groups()), got {type(params).__name__}"
            )
        out = list(params)
        if not out:
            raise InvalidArgumentError("params must hold at least one parameter group, got none")
        if not all(isinstance(g, Mapping) for g in out):
            raise InvalidArgumentError(
                "params must be a list of parameter groups (dicts with 'params', 'role', "
                "'primitive' and 'sigma', e.g. from DMP.pi2_groups()), got "
                f"{[type(g).__name__ for g in out]}"
            )
        return out

    def _check_group_set(self) -> None:
        """Settings that depend on all groups together: primitive indices, what the strategy
        explores."""
        prims = sorted({g["primitive"] for g in self.param_groups})
        if prims != list(range(len(prims))):
            raise InvalidArgumentError(
                f"group 'primitive' indices must be 0 … D−1 without gaps, got {prims}"
            )
        explores_shape, explores_goal, _ = STRATEGIES[self.strategy]

        def moving(role: str) -> bool:
            return any(
                g["role"] == role and bool((g["sigma"] > 0).any()) for g in self.param_groups
            )

        shape, goal = explores_shape and moving("shape"), explores_goal and moving("goal")
        explored = [r for r, e in (("shape", explores_shape), ("goal", explores_goal)) if e]
        if not (shape or goal):
            raise InvalidArgumentError(
                f"strategy {self.strategy!r} explores {' and '.join(explored)} groups, but no "
                f"such group has a sigma > 0: nothing would be learned; give them a sigma > 0 "
                "or choose another strategy"
            )
        if explores_goal and not goal and self.strategy in ("greedy", "hierarchical"):
            warnings.warn(
                f"strategy {self.strategy!r}: every goal group has sigma 0, so the goals stay "
                "fixed and only the shapes are learned (the same as strategy 'shape')",
                TorchDMPWarning,
                stacklevel=3,
            )
        if explores_shape and not shape and self.strategy == "greedy":
            warnings.warn(
                "strategy 'greedy': every shape group has sigma 0, so the shapes stay fixed "
                "and only the goals are learned (the same as strategy 'goal')",
                TorchDMPWarning,
                stacklevel=3,
            )

    # ------------------------------------------------------------------ groups
    def add_param_group(self, param_group: dict[str, Any]) -> None:
        """Add a group after checking its keys and values (see the class docstring)."""
        index = len(getattr(self, "param_groups", []))
        where = f"parameter group {index}"
        if not isinstance(param_group, Mapping):
            raise InvalidArgumentError(f"{where} must be a dict, got {type(param_group).__name__}")
        group = dict(param_group)
        unknown = sorted(str(k) for k in group if k not in GROUP_KEYS)
        if unknown:
            raise InvalidArgumentError(
                f"{where} has unknown keys {unknown}; a PI2 group may hold {list(GROUP_KEYS)}"
            )
        for key, meaning in (
            ("params", "one tensor"),
            ("role", "'shape' or 'goal'"),
            ("primitive", "the index d >= 0 of its primitive"),
            ("sigma", "the exploration standard deviation, a number or one per dimension"),
        ):
            if key not in group:
                raise InvalidArgumentError(f"{where} has no {key!r} key ({meaning})")
        params = group["params"]
        params = [params] if isinstance(params, torch.Tensor) else params
        if not isinstance(params, list | tuple) or len(params) != 1:
            got = len(params) if isinstance(params, list | tuple) else type(params).__name__
            raise InvalidArgumentError(f"{where}: 'params' must hold exactly one tensor, got {got}")
        p = params[0]
        if not isinstance(p, torch.Tensor) or not p.is_floating_point():
            raise InvalidArgumentError(
                f"{where}: 'params' must hold a floating-point tensor, got "
                f"{getattr(p, 'dtype', type(p).__name__)}"
            )
        if not p.is_leaf:
            raise InvalidArgumentError(
                f"{where}: 'params' must hold a leaf tensor (an nn.Parameter), not a computed one"
            )
        role = group["role"]
        if role not in ("shape", "goal"):
            raise InvalidArgumentError(f"{where}: 'role' must be 'shape' or 'goal', got {role!r}")
        primitive = group["primitive"]
        if isinstance(primitive, bool) or not isinstance(primitive, numbers.Integral):
            raise InvalidArgumentError(
                f"{where}: 'primitive' must be an int >= 0, got {primitive!r}"
            )
        if primitive < 0:
            raise InvalidArgumentError(
                f"{where}: 'primitive' must be an int >= 0, got {primitive!r}"
            )
        group["primitive"] = primitive = int(primitive)
        if role == "shape":
            if p.dim() != 2:
                raise InvalidArgumentError(
                    f"{where}: a shape parameter must have shape (n_dims, n_basis), got "
                    f"{tuple(p.shape)}"
                )
            group["activations"] = self._activations(group.get("activations"), p, where)
        else:
            if p.dim() != 1:
                raise InvalidArgumentError(
                    f"{where}: a goal parameter must have shape (n_dims,), got {tuple(p.shape)}"
                )
            if "activations" in group:
                raise InvalidArgumentError(f"{where}: only shape groups take 'activations'")
        group["sigma"] = self._sigma_tensor(group["sigma"], p.shape[0], where)
        if "decay" in group:
            group["decay"] = _checks.unit_interval(f"{where}: 'decay'", group["decay"])
        if "control_cost" in group:
            group["control_cost"] = _checks.nonnegative_float(
                f"{where}: 'control_cost'", group["control_cost"]
            )
        for j, other in enumerate(getattr(self, "param_groups", [])):
            q = other["params"][0]
            if q is p:
                raise InvalidArgumentError(f"{where} holds the same tensor as parameter group {j}")
            if other["role"] == role and other["primitive"] == primitive:
                raise InvalidArgumentError(
                    f"{where}: primitive {primitive} already has a {role} group (group {j}); "
                    "each primitive has at most one shape and one goal group"
                )
            if other["primitive"] == primitive and q.shape[0] != p.shape[0]:
                raise InvalidArgumentError(
                    f"{where}: primitive {primitive} has {q.shape[0]} dimensions in group {j} "
                    f"but {p.shape[0]} here"
                )
            if q.device != p.device:
                raise InvalidArgumentError(
                    f"{where}: parameter on {p.device}, but group {j}'s on {q.device}; all "
                    "parameters must be on one device"
                )
        group["params"] = list(params)
        # What Optimizer.add_param_group would do beyond the checks above (one leaf tensor,
        # in no other group): fill in the defaults and append. It is not called because
        # torch wraps it (like state_dict and zero_grad) in torch._disable_dynamo, whose
        # first call imports torch._dynamo, about 2 s, for an optimizer that is never compiled.
        for name, default in self.defaults.items():
            group.setdefault(name, default)
        self.param_groups.append(group)

    @staticmethod
    def _activations(act: Any, p: torch.Tensor, where: str) -> torch.Tensor:
        if (
            not isinstance(act, torch.Tensor)
            or act.dim() != 2
            or act.shape[1] != p.shape[1]
            or act.shape[0] < 1
        ):
            raise InvalidArgumentError(
                f"{where}: shape group 'activations' must be a (T, {p.shape[1]}) tensor, got "
                f"{tuple(act.shape) if isinstance(act, torch.Tensor) else type(act).__name__}"
            )
        if act.device != p.device:
            raise InvalidArgumentError(
                f"{where}: shape group 'activations' is on {act.device}, parameter on {p.device}"
            )
        if not act.is_floating_point():
            raise InvalidArgumentError(
                f"{where}: shape group 'activations' must be floating, got {act.dtype}"
            )
        a = act.detach()
        if not bool(torch.isfinite(a).all()) or bool((a < 0).any()):
            raise InvalidArgumentError(
                f"{where}: shape group 'activations' must be finite and >= 0"
            )
        # a time step with no active kernel (a DMP's settling phase) has M_t = 0 (θ has no
        # effect there); a kernel never active would leave Eq. 11's average undefined
        if not bool((a.sum(0) > 0).all()):
            raise InvalidArgumentError(
                f"{where}: shape group 'activations' has a kernel that is zero at every time "
                "step (the time average of Eq. 11 is undefined for it)"
            )
        return a

    @staticmethod
    def _sigma_tensor(sigma: Any, n_dims: int, where: str = "group") -> torch.Tensor:
        if isinstance(sigma, bool | str):
            raise InvalidArgumentError(f"{where}: 'sigma' must be numeric, got {sigma!r}")
        try:
            s = torch.as_tensor(sigma, dtype=torch.float64).detach().cpu().clone()
        except (TypeError, ValueError, RuntimeError) as err:
            raise InvalidArgumentError(f"{where}: 'sigma' must be numeric, got {sigma!r}") from err
        if s.dim() == 0:
            s = s.expand(n_dims).clone()
        if s.shape != (n_dims,):
            raise InvalidArgumentError(
                f"{where}: 'sigma' must be a number or have shape ({n_dims},), got {tuple(s.shape)}"
            )
        if not bool(torch.isfinite(s).all()) or bool((s < 0).any()):
            raise InvalidArgumentError(
                f"{where}: 'sigma' must be finite and >= 0, got {s.tolist()}"
            )
        return s

    @property
    def updates(self) -> int:
        """Number of updates u applied so far (the exponent of the decay γ^u); skipped steps
        do not count."""
        return self._updates

    @property
    def skipped_steps(self) -> int:
        """Steps skipped because fewer than ``min_valid`` roll-outs had a finite cost."""
        return self._skipped

    def __repr__(self) -> str:
        lines = [
            f"PI2(strategy={self.strategy!r}, n_rollouts={self.n_rollouts}, "
            f"eliteness={_fmt(self.eliteness)}, min_valid={self.min_valid}, "
            f"updates={self._updates}, skipped_steps={self._skipped}"
        ]
        for i, g in enumerate(self.param_groups):
            p = g["params"][0]
            name = "θ" if g["role"] == "shape" else "g"
            explored = "" if self._explored(g) else " (not explored by this strategy)"
            extra = f", T={g['activations'].shape[0]}" if g["role"] == "shape" else ""
            lines.append(
                f"  group {i}: {g['role']} of primitive {g['primitive']}, {name} "
                f"{tuple(p.shape)}{extra}, sigma={_fmt_sigma(g['sigma'])}, "
                f"decay={_fmt(g['decay'])}, control_cost={_fmt(g['control_cost'])}{explored}"
            )
        return "\n".join(lines) + ")"

    def _explored(self, group: dict[str, Any]) -> bool:
        shape, goal, _ = STRATEGIES[self.strategy]
        return shape if group["role"] == "shape" else goal

    def current_sigma(self, group: dict[str, Any]) -> torch.Tensor:
        """σ γ^u of a group for the next sample, (n_dims,); zero if the strategy skips it."""
        if not self._explored(group):
            return torch.zeros_like(group["sigma"])
        return group["sigma"] * group["decay"] ** self._updates

    # ------------------------------------------------------------------ exploration
    def sample(self) -> list[torch.Tensor]:
        """Draw the exploration noise of the next update, one (K, *param.shape) per group.

        The noise is remembered for :meth:`step`; a new call replaces an unused sample.
        Shape noise is constant over time within a roll-out; goal noise is per roll-out.
        It is drawn from the optimizer's generator in the parameter's dtype (standard normal
        times σ γ^u): a float64 model draws exactly the float64 stream of earlier versions, a
        float32 model draws float32 normals directly (five times faster than drawing float64
        and rounding, the same distribution, but another stream than earlier versions, which
        drew float64 and rounded).
        """
        self._check_parameters()
        noise = []
        sigmas = []
        for group in self.param_groups:
            p = group["params"][0]
            sigma = self.current_sigma(group)
            sigmas.append(sigma)
            if any(s > 0 for s in sigma.tolist()):
                eps = torch.randn(
                    (self.n_rollouts, *p.shape), generator=self._generator, dtype=p.dtype
                )
                sigma = sigma.to(p.dtype)
                eps = eps.mul_(sigma[:, None] if group["role"] == "shape" else sigma)
            else:
                eps = torch.zeros((self.n_rollouts, *p.shape), dtype=p.dtype)
            noise.append(eps.to(device=p.device))
        self._pending = noise
        self._pending_sigma = tuple(sigmas)
        return noise

    @contextmanager
    def explore(self, include_mean: bool = False) -> Iterator[list[torch.Tensor]]:
        """Context in which each parameter holds its K noisy copies θ + ε, (K, *shape).

        Args:
            include_mean: append the current, noise-free parameters as copy K, so each
                parameter holds (K + 1, *shape): the evaluation roll-out of the current policy
                then runs in the same batch as the exploration (worth it when a batch costs
                about as much as one roll-out, as with a simulator). :meth:`step` still takes
                the costs of the K noisy roll-outs only.

        Yields the noise (one (K, *shape) tensor per group). Inside the block the parameters
        do not require grad (PI² costs are data, never differentiated, so a roll-out builds
        no autograd graph); their values and ``requires_grad`` are restored on exit, also
        when the body raises.
        """
        if self._exploring:
            raise ExplorationError("explore() is already active; nested exploration is not allowed")
        noise = self.sample()
        saved = []
        self._exploring = True
        try:
            for group, eps in zip(self.param_groups, noise, strict=True):
                p = group["params"][0]
                saved.append((p, p.data, p.requires_grad))
                if include_mean:
                    eps = torch.cat([eps, torch.zeros_like(eps[:1])])
                p.data = p.data + eps
                p.requires_grad_(False)
            yield noise
        finally:
            for p, data, requires_grad in saved:
                p.data = data
                p.requires_grad_(requires_grad)
            self._exploring = False

    # ------------------------------------------------------------------ update
    @torch.no_grad()
    def step(  # type: ignore[override]
        self,
        immediate: torch.Tensor | Sequence[torch.Tensor],
        terminal: torch.Tensor | None = None,
    ) -> PI2Result:
        """Update θ and g from the costs of the pending sample (see the cost contract above).

        The work is linear in K and forms no (K, D, T) array. Per primitive: the cost-to-go
        of Eq. 7 is one float64 cumulative sum over the (K, T) costs, kept in reversed time
        order so that no flipped float64 copies are made
        (:func:`~torchdmp.pi2_updates.cost_to_go_reversed`); its control cost is one
        (K × B(B+1)/2) @ (B(B+1)/2 × T) product (:func:`~torchdmp.pi2_updates.control_terms`;
        the part ½ r |θ|² shared by all roll-outs is added exactly to the reported S_0); the
        probabilities of Eq. 9 are one float64 exponential of (K, T), and Eq. 10–11 one
        (D·B × K) @ (K × T) product (:func:`~torchdmp.pi2_updates.shape_update_fast`). Large
        K is processed in blocks of roll-outs, so that each block's float64 work stays in
        cache. float64 is kept where it matters numerically: the cost-to-go sums (over T
        steps, whose differences between roll-outs set the weights), the exponentials and
        their sums, and the (T, D·B)-sized work after the products; the two large products
        run in the model's dtype (float32 for a float32 model: the noise is exact in it, the
        weights in [0, 1] are rounded by at most 6e-8 relative, the control cost's
        roll-out-dependent part to about 1e-6 relative, and the updates agree with float64
        ones to about 1e-7 of their size; the tests hold them to 1e-5).

        One host sync decides the path: when every cost-to-go lies within ±1e300 (so every
        roll-out is valid and nothing overflows), Eq. 9 is computed directly
        (:func:`~torchdmp.pi2_updates.eliteness_weights_fast`); otherwise with
        :func:`~torchdmp.pi2_updates.eliteness_weights`, which gives invalid roll-outs weight
        0 and handles costs near the float64 limit. The two agree to rounding (1e-12).

        Returns:
            A :class:`PI2Result` with the per-roll-out costs and weights.
        """
        if self._exploring:
            raise ExplorationError("step() must be called after the explore() block, not inside")
        if self._pending is None:
            raise ExplorationError(
                "step() needs a pending sample: roll out inside `with opt.explore():` "
                "(or call sample()) before each step"
            )
        self._check_parameters()
        groups = self.param_groups
        n_prims = 1 + max(g["primitive"] for g in groups)
        device = groups[0]["params"][0].device
        k = self.n_rollouts
        imm, term = self._parse_costs(immediate, terminal, n_prims, device)

        # --- Eq. 7: cost-to-go S of every primitive, (K, T_d) float64 in reversed time
        shape_groups = {g["primitive"]: i for i, g in enumerate(groups) if g["role"] == "shape"}
        shapes: dict[int, tuple[int, torch.Tensor, upd.ShapeBasis]] = {}
        cost_to_go: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []  # (S, lo, hi)
        constants: list[tuple[int, torch.Tensor]] = []  # (d, ½ r |θ|² (N − 1))
        for d in range(n_prims):
            control = None
            if d in shape_groups:
                i = shape_groups[d]
                g = groups[i]
                act = g["activations"]
                if act.shape[0] != imm[d].shape[1]:
                    raise InvalidArgumentError(
                        f"immediate costs of primitive {d} have {imm[d].shape[1]} time steps, "
                        f"but its shape group's activations have {act.shape[0]}"
                    )
                theta = g["params"][0].detach()
                if self._explored(g):
                    eps = self._pending[i].to(_compute_dtype(theta.dtype))
                    basis = self._basis(i, g, eps.dtype)
                    shapes[d] = (i, eps, basis)
                    if g["control_cost"] > 0:
                        control = (theta, eps, basis, 0.5 * g["control_cost"])
                if g["control_cost"] > 0:
                    # the part of the control cost shared by all roll-outs (Σ_{j>0} ½ r |θ|²),
                    # left out of S (it moves no weight) and added exactly to S_0
                    theta64 = theta.to(torch.float64).reshape(-1)
                    constant = torch.dot(theta64, theta64) * (
                        0.5 * g["control_cost"] * (act.shape[0] - 1)
                    )
                    constants.append((d, constant))
            cost_to_go.append(upd.cost_to_go_reversed(imm[d], term[:, d], control))

        totals = torch.stack([s[:, -1] for s, _, _ in cost_to_go], dim=1)  # (K, D): S_0
        for d, constant in constants:
            totals[:, d] += constant
        hierarchical = STRATEGIES[self.strategy][2] == "subsequent"
        # Fast path, decided by one host sync: when every S_t of every primitive (its min and
        # max over roll-outs) and every S_0 lies within ±1e300 (not so for NaN or inf), all
        # roll-outs are valid and nothing in Eq. 9 can overflow.
        bounds = [m for _, lo, hi in cost_to_go for m in (lo, hi)] + [totals.reshape(-1)]
        fast = math.isfinite(self.eliteness * 1e10) and bool(
            torch.cat(bounds).abs().amax() < FAST_PATH_BOUND
        )
        valid: torch.Tensor | None = None
        if fast:
            n_valid = k
            if hierarchical:  # Eq. 14 and 20–21 in one call
                both = torch.cat([totals, upd.subsequent_costs(totals)], dim=1)
                w0, goal_w = upd.eliteness_weights_fast(both, self.eliteness).split(n_prims, 1)
            else:
                w0 = goal_w = upd.eliteness_weights_fast(totals, self.eliteness)
        else:
            # valid: finite S at every step (NaN or inf costs, or a cost-to-go that overflows)
            # and a finite sum over the primitives (Eq. 20); the others get weight 0
            valid = torch.isfinite(totals).all(1)
            for s, _, _ in cost_to_go:
                valid &= torch.isfinite(s).all(1)
            summed = upd.subsequent_costs(torch.where(valid[:, None], totals, 0.0))
            valid &= torch.isfinite(summed).all(1)
            n_valid = int(valid.sum())
            if n_valid == 0:
                self._raise_all_invalid(imm, term)
            w0 = upd.eliteness_weights(totals, self.eliteness, valid)  # Eq. 9 at t = 0, Eq. 14
            if hierarchical:
                goal_w = upd.eliteness_weights(summed, self.eliteness, valid)  # Eq. 20–21
            else:
                goal_w = w0
            if n_valid < k:
                totals = torch.where(valid[:, None], totals, torch.inf)
        sigmas = self._pending_sigma

        def result(skipped: bool) -> PI2Result:
            return PI2Result(
                costs=totals,
                total_costs=totals.sum(1),
                weights=w0,
                goal_weights=goal_w,
                effective_sample_size=upd.effective_sample_size(w0),
                n_invalid=k - n_valid,
                sigma=sigmas,
                skipped=skipped,
            )

        if n_valid < self.min_valid:
            self._pending = None
            self._skipped += 1
            warnings.warn(
                f"PI2 step skipped: only {n_valid} of {self.n_rollouts} roll-outs have a finite "
                f"cost, fewer than min_valid={self.min_valid}; parameters, sigma and the update "
                f"counter (u = {self._updates}) are unchanged",
                TorchDMPWarning,
                stacklevel=3,
            )
            return result(skipped=True)

        # --- Eq. 10–12 (θ) and 15–16 / 22–23 (g)
        updated: list[tuple[int, torch.Tensor, torch.Tensor]] = []
        for i, group in enumerate(groups):
            if not self._explored(group):
                continue
            p = group["params"][0]
            d = group["primitive"]
            if group["role"] == "shape":
                _, eps, basis = shapes[d]
                s, lo, hi = cost_to_go[d]
                if fast:
                    delta = upd.shape_update_fast(s, lo, hi, self.eliteness, eps, basis)
                else:
                    weights = upd.eliteness_weights(s, self.eliteness, valid)  # Eq. 9
                    delta = upd.shape_update_batched(weights, eps, basis)
            else:
                delta = upd.goal_update(goal_w[:, d], self._pending[i].to(torch.float64))
            updated.append((i, p, p.detach() + delta.to(p.dtype)))
        if updated and not bool(
            torch.isfinite(torch.cat([n.reshape(-1) for _, _, n in updated])).all()
        ):
            for i, _, new in updated:
                if not bool(torch.isfinite(new).all()):
                    group = groups[i]
                    raise NonFiniteError(
                        f"the update of parameter group {i} ({group['role']}, primitive "
                        f"{group['primitive']}) is not finite; no update was made (parameters "
                        "unchanged)"
                    )
        for _, p, new in updated:
            p.copy_(new)
        self._updates += 1
        self._pending = None
        return result(skipped=False)

    def _basis(self, index: int, group: dict[str, Any], dtype: torch.dtype) -> upd.ShapeBasis:
        """The time-reversed :class:`~torchdmp.pi2_updates.ShapeBasis` of a shape group,
        cached while its activations tensor (identity and in-place version) and dtype stay."""
        act = group["activations"]
        cached = self._bases.get(index)
        if cached is not None and cached[0] is act and cached[1:3] == (act._version, dtype):
            return cached[3]
        basis = upd.shape_basis(act, dtype, reverse=True)
        self._bases[index] = (act, act._version, dtype, basis)
        return basis

    @staticmethod
    def _raise_all_invalid(imm: list[torch.Tensor], term: torch.Tensor) -> None:
        finite = torch.isfinite(term).all(1)
        for c in imm:
            finite &= torch.isfinite(c).all(1)
        if not bool(finite.any()):
            raise NonFiniteError(
                "every roll-out has a non-finite cost; no update was made (parameters unchanged)"
            )
        raise NonFiniteError(
            "every roll-out has a non-finite cost or a cost-to-go that overflows float64; "
            "no update was made (parameters unchanged)"
        )

    def _check_parameters(self) -> None:
        params = [g["params"][0].detach().reshape(-1) for g in self.param_groups]
        if bool(torch.isfinite(torch.cat(params)).all()):
            return
        for i, group in enumerate(self.param_groups):
            if not bool(torch.isfinite(group["params"][0]).all()):
                raise NonFiniteError(
                    f"parameter of group {i} ({group['role']}, primitive {group['primitive']}) "
                    "contains NaN or inf"
                )

    def _parse_costs(
        self,
        immediate: torch.Tensor | Sequence[torch.Tensor],
        terminal: torch.Tensor | None,
        n_prims: int,
        device: torch.device,
    ) -> tuple[list[torch.Tensor], torch.Tensor]:
        k = self.n_rollouts
        if isinstance(immediate, torch.Tensor):
            if immediate.dim() == 2 and n_prims == 1:
                immediate = immediate[:, None, :]
            if immediate.dim() != 3 or immediate.shape[:2] != (k, n_prims):
                raise InvalidArgumentError(
                    f"immediate must have shape (K={k}, D={n_prims}, T), "
                    f"got {tuple(immediate.shape)}"
                )
            parts = list(immediate.unbind(1))
        else:
            parts = list(immediate)
            if len(parts) != n_prims:
                raise InvalidArgumentError(
                    f"immediate must hold one (K, T_d) tensor per primitive ({n_prims}), "
                    f"got {len(parts)}"
                )
        out = []
        for d, c in enumerate(parts):
            if not isinstance(c, torch.Tensor) or c.dim() != 2 or c.shape[0] != k:
                raise InvalidArgumentError(
                    f"immediate costs of primitive {d} must have shape (K={k}, T), got "
                    f"{getattr(c, 'shape', type(c).__name__)}"
                )
            out.append(self._cost_tensor("immediate", c, device))
        if terminal is None:
            term = torch.zeros(k, n_prims, dtype=torch.float64, device=device)
        else:
            if not isinstance(terminal, torch.Tensor):
                raise InvalidArgumentError(
                    f"terminal must be a tensor, got {type(terminal).__name__}"
                )
            if terminal.dim() == 1 and n_prims == 1:
                terminal = terminal[:, None]
            if terminal.shape != (k, n_prims):
                raise InvalidArgumentError(
                    f"terminal must have shape (K={k}, D={n_prims}), got {tuple(terminal.shape)}"
                )
            term = self._cost_tensor("terminal", terminal, device).to(torch.float64)
        return out, term

    @staticmethod
    def _cost_tensor(name: str, c: torch.Tensor, device: torch.device) -> torch.Tensor:
        if not c.is_floating_point():
            raise InvalidArgumentError(f"{name} costs must be a floating tensor, got {c.dtype}")
        if c.device != device:
            raise InvalidArgumentError(
                f"{name} costs are on device {c.device}, parameters on device {device}"
            )
        return c.detach()

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Optimizer state including the random generator, the update counter and settings.

        A pending (unconsumed) sample is not saved; save after :meth:`step`.
        """
        for pre_hook in self._optimizer_state_dict_pre_hooks.values():
            pre_hook(self)
        # Optimizer.state_dict's packing (parameters as indices), without its
        # torch._disable_dynamo wrapper (see add_param_group)
        index: dict[int, int] = {}
        packed_groups = []
        for group in self.param_groups:
            packed = {key: value for key, value in group.items() if key != "params"}
            packed["params"] = [index.setdefault(id(p), len(index)) for p in group["params"]]
            packed_groups.append(packed)
        state = {
            (index[id(key)] if isinstance(key, torch.Tensor) else key): value
            for key, value in self.state.items()
        }
        sd: dict[str, Any] = {"state": state, "param_groups": packed_groups}
        for post_hook in self._optimizer_state_dict_post_hooks.values():
            hook_result = post_hook(self, sd)
            if hook_result is not None:
                sd = hook_result
        sd["pi2"] = {
            "updates": self._updates,
            "skipped_steps": self._skipped,
            "generator": self._generator.get_state(),
            "n_rollouts": self.n_rollouts,
            "strategy": self.strategy,
            "eliteness": self.eliteness,
            "min_valid": self.min_valid,
        }
        return sd

    def zero_grad(self, set_to_none: bool = True) -> None:
        """Reset the parameters' gradients, as :meth:`torch.optim.Optimizer.zero_grad` does
        (PI² itself never uses them), without importing torch._dynamo (see
        :meth:`add_param_group`)."""
        for group in self.param_groups:
            for p in group["params"]:
                if p.grad is None:
                    continue
                if set_to_none:
                    p.grad = None
                else:
                    if p.grad.grad_fn is not None:
                        p.grad.detach_()
                    else:
                        p.grad.requires_grad_(False)
                    p.grad.zero_()

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        """Restore a state saved by :meth:`state_dict`; the next update equals the one an
        uninterrupted run would have made.

        Restored: the update counter, the skipped-step counter, the random generator, and per
        group ``sigma``, ``decay`` and ``control_cost``. The state must fit this optimizer:
        the same groups (role, primitive, dimensions, activations of shape (T, B) and the same
        values), and the same K, strategy, eliteness and min_valid as given to the
        constructor (a saved state never overrides them). Otherwise
        :class:`~torchdmp.exceptions.InvalidArgumentError` names every difference and nothing
        changes: the load is all or nothing.
        """
        new_groups, extra = self._validated_state(state_dict)
        generator = torch.Generator()
        generator.set_state(extra["generator"])
        for group, values in zip(self.param_groups, new_groups, strict=True):
            group.update(values)
        self._updates = int(extra["updates"])
        self._skipped = int(extra.get("skipped_steps", 0))
        self._generator = generator
        self._pending = None

    def _validated_state(
        self, state_dict: Mapping[str, Any]
    ) -> tuple[list[dict[str, Any]], Mapping[str, Any]]:
        """Check a saved state against this optimizer; the per-group values to restore."""
        if not isinstance(state_dict, Mapping):
            raise InvalidArgumentError(
                "state_dict must be a dict saved by PI2.state_dict, got "
                f"{type(state_dict).__name__}"
            )
        extra = state_dict.get("pi2")
        if not isinstance(extra, Mapping):
            raise InvalidArgumentError("state_dict has no 'pi2' entry: not saved by PI2.state_dict")
        saved_groups = state_dict.get("param_groups")
        if not isinstance(saved_groups, list | tuple) or not all(
            isinstance(g, Mapping) for g in saved_groups
        ):
            raise InvalidArgumentError(
                "state_dict['param_groups'] must be a list of dicts, as saved by PI2.state_dict"
            )
        missing = [k for k in ("updates", "generator", "n_rollouts", "strategy", "eliteness")]
        missing = [k for k in missing if k not in extra]
        if missing:
            raise InvalidArgumentError(f"state_dict['pi2'] lacks {missing}")
        strategy = extra["strategy"]
        if not isinstance(strategy, str) or strategy not in STRATEGIES:
            raise InvalidArgumentError(
                f"state_dict['pi2']['strategy'] must be one of {sorted(STRATEGIES)}, got "
                f"{strategy!r}"
            )
        k = _checks.positive_int("state_dict['pi2']['n_rollouts']", extra["n_rollouts"], 2)
        h = _checks.positive_float("state_dict['pi2']['eliteness']", extra["eliteness"])
        updates = extra["updates"]
        _checks.positive_int("state_dict['pi2']['updates']", updates, minimum=0)
        _checks.positive_int(
            "state_dict['pi2']['skipped_steps']", extra.get("skipped_steps", 0), minimum=0
        )
        gen = extra["generator"]
        try:
            torch.Generator().set_state(gen)
        except (TypeError, RuntimeError, ValueError) as err:
            raise InvalidArgumentError(
                "state_dict['pi2']['generator'] is not a torch.Generator state (a uint8 "
                f"tensor from Generator.get_state()): {err}"
            ) from None
        diffs = []
        for name, saved, here in (
            ("strategy", strategy, self.strategy),
            ("n_rollouts", k, self.n_rollouts),
            ("eliteness", h, self.eliteness),
            ("min_valid", extra.get("min_valid", self.min_valid), self.min_valid),
        ):
            if saved != here:
                diffs.append(f"{name}: saved {saved!r}, this optimizer {here!r}")
        if len(saved_groups) != len(self.param_groups):
            diffs.append(
                f"parameter groups: saved {len(saved_groups)}, this optimizer "
                f"{len(self.param_groups)}"
            )
        new_groups = []
        for i, (saved, group) in enumerate(zip(saved_groups, self.param_groups, strict=False)):
            where = f"state_dict parameter group {i}"
            p = group["params"][0]
            for key in ("role", "primitive"):
                if saved.get(key) != group[key]:
                    diffs.append(f"group {i} {key}: saved {saved.get(key)!r}, here {group[key]!r}")
            if len(saved.get("params", ())) != 1:
                diffs.append(f"group {i}: saved with {len(saved.get('params', ()))} parameters")
            if "sigma" not in saved:
                raise InvalidArgumentError(f"{where} has no 'sigma'")
            sigma = saved["sigma"]
            if (
                isinstance(sigma, torch.Tensor)
                and sigma.dim() == 1
                and sigma.shape[0] != p.shape[0]
            ):
                diffs.append(f"group {i} dimensions: saved {sigma.shape[0]}, here {p.shape[0]}")
                continue
            values = {"sigma": self._sigma_tensor(sigma, p.shape[0], where)}
            for key, check in (
                ("decay", _checks.unit_interval),
                ("control_cost", _checks.nonnegative_float),
            ):
                values[key] = check(f"{where}: {key!r}", saved.get(key, group[key]))
            if group["role"] == "shape":
                act = saved.get("activations")
                here = group["activations"]
                if not isinstance(act, torch.Tensor) or tuple(act.shape) != tuple(here.shape):
                    got = tuple(act.shape) if isinstance(act, torch.Tensor) else act
                    diffs.append(
                        f"group {i} activations (T, n_basis): saved {got}, here "
                        f"{tuple(here.shape)} (a state of a DMP with other n_basis or duration/dt)"
                    )
                elif not torch.allclose(
                    act.detach().to("cpu", torch.float64),
                    here.detach().to("cpu", torch.float64),
                    rtol=1e-6,
                    atol=1e-9,
                ):
                    diffs.append(
                        f"group {i} activations differ in value (a state of a DMP with other "
                        "basis functions)"
                    )
            new_groups.append(values)
        if diffs:
            raise InvalidArgumentError(
                "state_dict does not fit this optimizer (nothing was loaded): " + "; ".join(diffs)
            )
        return new_groups, extra
