r"""What every roll-out–based optimizer of torchdmp shares: :class:`RolloutOptimizer`.

PI², PI^BB and CMA-ES all improve a policy from the costs of K noisy roll-outs. They share
the loop and its contract, and differ only in how they sample the noise and how they turn
costs into an update:

.. code-block:: text

    for u = 0, 1, …
        with opt.explore():          # every parameter holds its K noisy copies (K, *shape)
            rollout = policy()       # the user's code: a DMP, a simulator, a robot
        opt.step(immediate, terminal)    # costs of exactly that sample → update

This module holds the shared part: parameter groups (from :meth:`DMP.pi2_groups` /
:meth:`DMPSequence.pi2_groups`) and their validation, :meth:`~RolloutOptimizer.explore`,
the cost contract and its parsing, the treatment of non-finite costs, ``min_valid``
skipping, the optimizer's own random generator and the state dict with its all-or-nothing
settings check on load. A subclass supplies

* :meth:`~RolloutOptimizer._draw_noise` — the K perturbations of one update;
* ``step`` — the update rule, built from :meth:`~RolloutOptimizer._parse_step`,
  :meth:`~RolloutOptimizer._skip_if_too_few` and :meth:`~RolloutOptimizer._apply`;

and optionally :meth:`~RolloutOptimizer._explored` (which groups a strategy explores),
:meth:`~RolloutOptimizer.current_sigma`, :meth:`~RolloutOptimizer._check_exploration`,
:meth:`~RolloutOptimizer._settings` (optimizer-wide settings a saved state must match) and
:meth:`~RolloutOptimizer._extra_state` / :meth:`~RolloutOptimizer._prepare_extra_state` /
:meth:`~RolloutOptimizer._load_extra_state` (e.g. an adapted covariance, an external
library's search state).

**Black-box cost of a roll-out.** :meth:`RolloutOptimizer.episode_costs` is the cost that
PI^BB and CMA-ES rank, one number per roll-out k and primitive d:

.. code-block:: text

    J_{d,k} = φ_{d,k} + Σ_{t=0}^{T_d−1} r_{d,t,k} + T_d · ½ (θ_d + ε_d,k)ᵀ R_d (θ_d + ε_d,k)
    J_k     = Σ_d J_{d,k}

i.e. Eq. 7's S(τ_0) with the control cost of the *perturbed* parameters (no projection M_t:
a black-box optimizer perturbs θ as a whole) counted at every one of the T_d samples — the
same ½θᵀRθ per sample that a noise-free evaluation of the via-point task sums (Eq. 17).
"""

from __future__ import annotations

import numbers
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch.optim import Optimizer

from torchdmp import _checks
from torchdmp import reproducible as rp
from torchdmp.exceptions import (
    ExplorationError,
    InvalidArgumentError,
    NonFiniteError,
    TorchDMPWarning,
)
from torchdmp.reproducible_linalg import ipow

#: keys a parameter group may hold
GROUP_KEYS = ("params", "role", "primitive", "sigma", "activations", "decay", "control_cost")


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def cost_summary(total_costs: torch.Tensor) -> str:
    """'min …, mean …, max …' of the finite costs of a step (for result reprs)."""
    finite = total_costs[torch.isfinite(total_costs)]
    if not finite.numel():
        return "none finite"
    return (
        f"min {_fmt(finite.min().item())}, mean {_fmt(finite.mean().item())}, "
        f"max {_fmt(finite.max().item())}"
    )


def _fmt_sigma(sigma: torch.Tensor) -> str:
    values = sigma.tolist()
    if len(set(values)) == 1:
        return _fmt(values[0])
    return "[" + ", ".join(_fmt(v) for v in values) + "]"


@dataclass(frozen=True, repr=False)
class RolloutResult:
    """What one step of a black-box :class:`RolloutOptimizer` saw and did.

    It has the fields :class:`~torchdmp.monitor.TensorBoardMonitor` reads from a
    :class:`~torchdmp.PI2Result` (``total_costs``, ``sigma``, ``effective_sample_size``,
    ``n_invalid``, ``skipped``), so the monitor logs any of these optimizers unchanged.

    Attributes:
        costs: (K, D) cost J_{d,k} of each roll-out and primitive (see
            :meth:`RolloutOptimizer.episode_costs`); inf for an invalid roll-out.
        total_costs: (K,) J_k = Σ_d J_{d,k}, the number the update ranks.
        weights: (K,) the weight of each roll-out in the update of the mean.
        effective_sample_size: (1,) 1/Σ_k P_k² of ``weights``.
        n_invalid: roll-outs with a non-finite cost (given weight 0).
        sigma: per parameter group, the standard deviation per dimension (n_dims,) with
            which this sample was drawn (for a shape group the largest over its basis
            functions).
        skipped: True when fewer than ``min_valid`` roll-outs had a finite cost and no update
            was made.
    """

    costs: torch.Tensor
    total_costs: torch.Tensor
    weights: torch.Tensor
    effective_sample_size: torch.Tensor
    n_invalid: int
    sigma: tuple[torch.Tensor, ...]
    skipped: bool = False

    def __repr__(self) -> str:
        k, d = self.costs.shape
        costs = cost_summary(self.total_costs)
        ess = _fmt(float(self.effective_sample_size.reshape(-1)[0]))
        return (
            f"{type(self).__name__}(K={k}, D={d}, total_costs: {costs}, "
            f"n_invalid={self.n_invalid}, effective_sample_size={ess}, skipped={self.skipped})"
        )


@dataclass(frozen=True)
class ParsedCosts:
    """Costs of one step after :meth:`RolloutOptimizer._parse_step`, float64.

    Attributes:
        immediate: D tensors (K, T_d); zero in invalid roll-outs.
        terminal: (K, D); zero in invalid roll-outs.
        valid: (K,) True where every cost of the roll-out is finite.
    """

    immediate: list[torch.Tensor]
    terminal: torch.Tensor
    valid: torch.Tensor


class RolloutOptimizer(Optimizer):
    r"""Base class of optimizers that learn from the costs of K noisy roll-outs.

    Parameter groups, the exploration context, the cost contract, non-finite costs,
    ``min_valid`` and saved states work as described for :class:`~torchdmp.PI2`:

    **Loop.** Inside ``with opt.explore():`` every parameter temporarily holds its K noisy
    copies, shape (K, *param.shape); :meth:`step` then takes the costs of exactly that
    sample. A step without a pending sample is an
    :class:`~torchdmp.exceptions.ExplorationError`.

    **Cost contract.** ``immediate``: a (K, D, T) tensor, or a sequence of D tensors
    (K, T_d); for one primitive also (K, T). ``terminal``: (K, D), (K,) for one primitive,
    or None (zero). Do not add the control cost of θ: the optimizer adds it from the
    group's ``control_cost`` r. Costs of any floating dtype are used in float64.

    **Non-finite costs.** A roll-out with any NaN or inf cost gets weight zero; if none is
    finite, :class:`~torchdmp.exceptions.NonFiniteError` is raised and nothing changes. With
    fewer than ``min_valid`` finite roll-outs the step is skipped (a
    :class:`~torchdmp.exceptions.TorchDMPWarning`, ``result.skipped``, :attr:`updates`
    unchanged, :attr:`skipped_steps` + 1).

    **Saved states.** :meth:`state_dict` holds, under ``state_dict()[STATE_KEY]``, the update
    counter, the random generator and the optimizer-wide settings; :meth:`load_state_dict`
    restores it only if those settings equal this optimizer's and the groups fit, otherwise
    it names every difference and changes nothing.

    Args:
        params: parameter groups, best made by :meth:`DMP.pi2_groups` or
            :meth:`DMPSequence.pi2_groups` (keys ``params``, ``role``, ``primitive``,
            ``sigma`` and for shape groups ``activations``; optional ``decay`` and
            ``control_cost``).
        n_rollouts: K, roll-outs per update (at least 2).
        decay: default γ of σ_u = σ γ^u.
        eliteness: h of Eq. 9 (for optimizers that use it).
        control_cost: default r of R = r I.
        seed: seed of the optimizer's random generator, an integer in [0, 2⁶⁴) (default:
            drawn from torch).
        min_valid: fewest roll-outs with a finite cost for an update (default 2, at most K).
    """

    #: key of this optimizer's own entry in :meth:`state_dict`
    STATE_KEY: ClassVar[str] = "rollout"

    def __init__(
        self,
        params: Iterable[torch.Tensor] | Iterable[dict[str, Any]],
        n_rollouts: int = 8,
        *,
        decay: float = 1.0,
        eliteness: float = 10.0,
        control_cost: float = 0.0,
        seed: int | None = None,
        min_valid: int = 2,
    ) -> None:
        self.n_rollouts = _checks.positive_int("n_rollouts", n_rollouts, minimum=2)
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
        self._pending_sigma: tuple[torch.Tensor, ...] = ()  # σ of the pending sample, per group
        self._exploring = False
        super().__init__(self._group_list(params), defaults)
        self._check_group_set()

    # ------------------------------------------------------------------ groups
    @staticmethod
    def _group_list(params: Any) -> list:
        """``params`` as a non-empty list of groups, with a clear error."""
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
        """Settings that depend on all groups together: primitive indices, then
        :meth:`_check_exploration`."""
        prims = sorted({g["primitive"] for g in self.param_groups})
        if prims != list(range(len(prims))):
            raise InvalidArgumentError(
                f"group 'primitive' indices must be 0 … D−1 without gaps, got {prims}"
            )
        self._check_exploration()

    def _check_exploration(self) -> None:
        """Raise when no explored group has a sigma > 0 (nothing would be learned).

        PI² overrides this with its per-strategy messages and warnings.
        """
        if not any(self._explored(g) and bool((g["sigma"] > 0).any()) for g in self.param_groups):
            raise InvalidArgumentError(
                f"{type(self).__name__}: no parameter group has a sigma > 0, so nothing would "
                "be explored or learned; give at least one group (shape or goal) a sigma > 0"
            )

    def _explored(self, group: dict[str, Any]) -> bool:
        """Whether the optimizer explores this group at all (default: every group; its
        sigma may still be 0). PI²'s strategies explore only shape or only goal groups."""
        return True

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
                f"{where} has unknown keys {unknown}; a {type(self).__name__} group may hold "
                f"{list(GROUP_KEYS)}"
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
        if (
            isinstance(primitive, bool)
            or not isinstance(primitive, numbers.Integral)
            or primitive < 0
        ):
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
        # first call imports torch._dynamo (2–4 s) for an optimizer that is never compiled.
        for name, default in self.defaults.items():
            group.setdefault(name, default)
        self.param_groups.append(group)

    @staticmethod
    def _activations(act: Any, p: torch.Tensor, where: str) -> torch.Tensor:
        """A shape group's kernel activations w (T, B), checked."""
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
        # effect there); a kernel never active would leave PI²'s time average (Eq. 11)
        # undefined
        if not bool((a.sum(0) > 0).all()):
            raise InvalidArgumentError(
                f"{where}: shape group 'activations' has a kernel that is zero at every time "
                "step (the time average of Eq. 11 is undefined for it)"
            )
        return a

    @staticmethod
    def _sigma_tensor(sigma: Any, n_dims: int, where: str = "group") -> torch.Tensor:
        """``sigma`` as a float64 CPU tensor (n_dims,), finite and >= 0."""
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

    # ------------------------------------------------------------------ properties
    @property
    def updates(self) -> int:
        """Number of updates u applied so far (the u of σ γ^u); skipped steps do not count."""
        return self._updates

    @property
    def skipped_steps(self) -> int:
        """Steps skipped because fewer than ``min_valid`` roll-outs had a finite cost."""
        return self._skipped

    @property
    def n_primitives(self) -> int:
        """D, the number of primitives the groups belong to."""
        return 1 + max(g["primitive"] for g in self.param_groups)

    def current_sigma(self, group: dict[str, Any]) -> torch.Tensor:
        """σ γ^u of a group for the next sample, (n_dims,); zero if it is not explored.

        γ^u by repeated squaring (:func:`~torchdmp.reproducible_linalg.ipow`), the same bits
        everywhere (C's ``pow`` need not be)."""
        if not self._explored(group):
            return torch.zeros_like(group["sigma"])
        return group["sigma"] * ipow(group["decay"], self._updates)

    def _describe(self) -> str:
        """Optimizer-wide settings for :meth:`__repr__`."""
        return (
            f"n_rollouts={self.n_rollouts}, eliteness={_fmt(self.eliteness)}, "
            f"min_valid={self.min_valid}"
        )

    #: what :meth:`__repr__` appends to a group the optimizer does not explore
    _NOT_EXPLORED: ClassVar[str] = " (not explored)"

    def __repr__(self) -> str:
        lines = [
            f"{type(self).__name__}({self._describe()}, updates={self._updates}, "
            f"skipped_steps={self._skipped}"
        ]
        for i, g in enumerate(self.param_groups):
            p = g["params"][0]
            name = "θ" if g["role"] == "shape" else "g"
            explored = "" if self._explored(g) else self._NOT_EXPLORED
            extra = f", T={g['activations'].shape[0]}" if g["role"] == "shape" else ""
            lines.append(
                f"  group {i}: {g['role']} of primitive {g['primitive']}, {name} "
                f"{tuple(p.shape)}{extra}, sigma={_fmt_sigma(g['sigma'])}, "
                f"decay={_fmt(g['decay'])}, control_cost={_fmt(g['control_cost'])}{explored}"
            )
        return "\n".join(lines) + ")"

    # ------------------------------------------------------------------ flat vectors
    def _flat_groups(self) -> list[int]:
        """Indices of the groups that the flat parameter vector holds: explored groups with
        a sigma > 0 anywhere, in group order (each flattened row-major)."""
        return [
            i
            for i, g in enumerate(self.param_groups)
            if self._explored(g) and bool((g["sigma"] > 0).any())
        ]

    def _flat_sigma(self) -> torch.Tensor:
        """The initial standard deviation of every flat coordinate, (n,), float64: a shape
        group's σ of dimension d for each of its basis functions."""
        parts = []
        for i in self._flat_groups():
            g = self.param_groups[i]
            p = g["params"][0]
            s = g["sigma"]
            parts.append(s[:, None].expand(p.shape).reshape(-1) if p.dim() == 2 else s)
        return torch.cat(parts)

    def _flatten(self, tensors: Sequence[torch.Tensor]) -> torch.Tensor:
        """One (K, *shape) tensor per group → (K, n) float64 over :meth:`_flat_groups`."""
        return torch.cat(
            [tensors[i].detach().to(torch.float64).flatten(1) for i in self._flat_groups()], 1
        )

    def _unflatten(self, flat: torch.Tensor) -> list[torch.Tensor]:
        """(K, n) → one (K, *shape) tensor per group, in the group's dtype and device; zero
        for groups outside :meth:`_flat_groups`."""
        k = flat.shape[0]
        out: list[torch.Tensor] = []
        offset = 0
        members = set(self._flat_groups())
        for i, g in enumerate(self.param_groups):
            p = g["params"][0]
            if i in members:
                part = flat[:, offset : offset + p.numel()].reshape(k, *p.shape)
                offset += p.numel()
            else:
                part = torch.zeros((k, *p.shape), dtype=torch.float64)
            out.append(part.to(dtype=p.dtype, device=p.device))
        return out

    def _flat_parameters(self) -> torch.Tensor:
        """The current values of :meth:`_flat_groups`, (n,) float64."""
        values = [g["params"][0].detach()[None] for g in self.param_groups]
        return self._flatten(values)[0].cpu()

    # ------------------------------------------------------------------ exploration
    def _draw_noise(self) -> list[torch.Tensor]:
        """The perturbations of the next update, one (K, *param.shape) per group, in the
        parameter's dtype and device (zero for groups that are not explored).

        The default is :meth:`_diagonal_noise`; PI^BB's and PI²'s covariance adaptation and
        CMA-ES override it.
        """
        return self._diagonal_noise()

    def _diagonal_noise(self) -> list[torch.Tensor]:
        r"""Independent Gaussian noise with the pending sample's standard deviations.

        .. code-block:: text

            ε_{k,j,b} = σ_{u,j} z_{k,j,b},  z ~ N(0, 1)   (shape group: dimension j, basis b)
            ε_{k,j}   = σ_{u,j} z_{k,j}                   (goal group: dimension j)

        with σ_u = :meth:`current_sigma` (σ γ^u). z is drawn from the optimizer's generator
        in the parameter's dtype, group by group (a group with σ_u = 0 draws nothing): a
        float64 model draws the float64 stream, a float32 model float32 normals directly
        (five times faster than drawing float64 and rounding, the same distribution). PI²
        and PI^BB therefore explore with the same first sample for one seed.
        """
        noise = []
        for group, sigma in zip(self.param_groups, self._pending_sigma, strict=True):
            p = group["params"][0]
            if any(s > 0 for s in sigma.tolist()):
                eps = torch.randn(
                    (self.n_rollouts, *p.shape), generator=self._generator, dtype=p.dtype
                )
                sigma = sigma.to(p.dtype)
                eps = eps.mul_(sigma[:, None] if group["role"] == "shape" else sigma)
            else:
                eps = torch.zeros((self.n_rollouts, *p.shape), dtype=p.dtype)
            noise.append(eps.to(device=p.device))
        return noise

    def sample(self) -> list[torch.Tensor]:
        """Draw the exploration noise of the next update, one (K, *param.shape) per group.

        The noise is remembered for :meth:`step`, together with each group's
        :meth:`current_sigma`; a new call replaces an unused sample.
        """
        self._check_parameters()
        self._pending_sigma = tuple(self.current_sigma(g) for g in self.param_groups)
        self._pending = self._draw_noise()
        return self._pending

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
        do not require grad (the costs are data, never differentiated, so a roll-out builds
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

    def _check_parameters(self) -> None:
        """Raise :class:`NonFiniteError` if a parameter holds NaN or inf (one host sync
        when all are finite)."""
        params = [g["params"][0].detach().reshape(-1) for g in self.param_groups]
        if bool(torch.isfinite(torch.cat(params)).all()):
            return
        for i, group in enumerate(self.param_groups):
            if not bool(torch.isfinite(group["params"][0]).all()):
                raise NonFiniteError(
                    f"parameter of group {i} ({group['role']}, primitive {group['primitive']}) "
                    "contains NaN or inf"
                )

    def zero_grad(self, set_to_none: bool = True) -> None:
        """Reset the parameters' gradients, as :meth:`torch.optim.Optimizer.zero_grad` does
        (these optimizers never use them), without importing torch._dynamo (see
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

    # ------------------------------------------------------------------ costs
    def _parse_step(
        self,
        immediate: torch.Tensor | Sequence[torch.Tensor],
        terminal: torch.Tensor | None,
    ) -> ParsedCosts:
        """The checks every ``step`` starts with, and its costs parsed.

        Raises :class:`ExplorationError` outside the loop's order,
        :class:`InvalidArgumentError` for costs that break the contract and
        :class:`NonFiniteError` when no roll-out is finite.
        """
        self._begin_step()
        device = self.param_groups[0]["params"][0].device
        imm, term = self._parse_costs(immediate, terminal, self.n_primitives, device)
        valid = torch.stack(
            [torch.isfinite(c).all(-1) for c in imm] + [torch.isfinite(term).all(-1)]
        ).all(0)  # (K,)
        if not bool(valid.any()):
            raise NonFiniteError(
                "every roll-out has a non-finite cost; no update was made (parameters unchanged)"
            )
        imm = [torch.where(valid[:, None], c, 0.0) for c in imm]
        term = torch.where(valid[:, None], term, 0.0)
        for g in self.param_groups:
            if g["role"] == "shape":
                d, t = g["primitive"], g["activations"].shape[0]
                if imm[d].shape[1] != t:
                    raise InvalidArgumentError(
                        f"immediate costs of primitive {d} have {imm[d].shape[1]} time steps, "
                        f"but its shape group's activations have {t}"
                    )
        return ParsedCosts(imm, term, valid)

    def _begin_step(self) -> None:
        """The checks every ``step`` starts with: called after :meth:`explore` (not inside
        it) with a pending sample (else :class:`ExplorationError`), finite parameters."""
        if self._exploring:
            raise ExplorationError("step() must be called after the explore() block, not inside")
        if self._pending is None:
            raise ExplorationError(
                "step() needs a pending sample: roll out inside `with opt.explore():` "
                "(or call sample()) before each step"
            )
        self._check_parameters()

    def _parse_costs(
        self,
        immediate: torch.Tensor | Sequence[torch.Tensor],
        terminal: torch.Tensor | None,
        n_prims: int,
        device: torch.device,
        immediate_float64: bool = True,
    ) -> tuple[list[torch.Tensor], torch.Tensor]:
        """The cost contract: D tensors (K, T_d) and (K, D) float64.

        Args:
            immediate: see the class docstring.
            terminal: see the class docstring.
            n_prims: D.
            device: the parameters' device, which the costs must be on.
            immediate_float64: convert the immediate costs to float64 (False: keep their
                dtype, detached; PI² converts them while flipping them in time, which saves
                a copy).
        """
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
            c = self._cost_tensor("immediate", c, device)
            out.append(c.to(torch.float64) if immediate_float64 else c)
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

    def episode_costs(self, costs: ParsedCosts) -> tuple[torch.Tensor, torch.Tensor]:
        """The black-box cost of each roll-out and primitive (see the module docstring).

        J_{d,k} = φ_{d,k} + Σ_t r_{d,t,k} + T_d ½ r_d |θ_d + ε_{d,k}|², with the pending
        sample's ε. A roll-out whose costs are not finite, or whose sum overflows, is
        invalid: its J is inf. The sums are :func:`~torchdmp.reproducible.fsum`'s (a fixed
        order, so the same bits on every CPU and thread count, each roll-out's J depending
        only on its own costs).

        Returns:
            ``(J, valid)``: (K, D) float64 and the updated (K,) validity.
        """
        assert self._pending is not None
        per_prim = torch.stack([rp.fsum(c, 1) for c in costs.immediate], 1) + costs.terminal
        for i, g in enumerate(self.param_groups):
            r = g["control_cost"]
            if g["role"] != "shape" or r <= 0:
                continue
            d = g["primitive"]
            theta = g["params"][0].detach().to(torch.float64)  # (n_dims, B)
            perturbed = theta + self._pending[i].to(torch.float64)  # (K, n_dims, B)
            n_steps = costs.immediate[d].shape[1]
            squares = (perturbed * perturbed).flatten(1)  # (K, n_dims·B)
            per_prim[:, d] += n_steps * 0.5 * r * rp.fsum(squares, 1)
        valid = costs.valid & torch.isfinite(per_prim).all(1) & torch.isfinite(rp.fsum(per_prim, 1))
        if not bool(valid.any()):
            raise NonFiniteError(
                "every roll-out has a non-finite cost or one whose sum overflows float64; "
                "no update was made (parameters unchanged)"
            )
        return torch.where(valid[:, None], per_prim, torch.inf), valid

    # ------------------------------------------------------------------ update helpers
    def _skip_if_too_few(self, valid: torch.Tensor | int) -> bool:
        """With fewer than ``min_valid`` finite roll-outs: consume the sample, count a
        skipped step, warn, and return True (the caller returns a skipped result).

        Args:
            valid: (K,) True for the roll-outs with a finite cost, or their number.
        """
        n_valid = valid if isinstance(valid, int) else int(valid.sum())
        if n_valid >= self.min_valid:
            return False
        self._pending = None
        self._skipped += 1
        warnings.warn(
            f"{type(self).__name__} step skipped: only {n_valid} of {self.n_rollouts} roll-outs "
            f"have a finite cost, fewer than min_valid={self.min_valid}; parameters, sigma and "
            f"the update counter (u = {self._updates}) are unchanged",
            TorchDMPWarning,
            stacklevel=5,  # _skip_if_too_few, step, no_grad, Optimizer hook, caller
        )
        return True

    def _apply(self, new_values: Sequence[torch.Tensor | None]) -> None:
        """Set every group's parameter to its new value (None: unchanged), all or nothing:
        if any new value is not finite, raise :class:`NonFiniteError` first. Then count the
        update and consume the sample."""
        news = [n.reshape(-1) for n in new_values if n is not None]
        if news and not bool(torch.isfinite(torch.cat(news)).all()):  # one host sync
            self._raise_non_finite_update(new_values)
        for group, new in zip(self.param_groups, new_values, strict=True):
            if new is not None:
                p = group["params"][0]
                p.copy_(new.to(dtype=p.dtype, device=p.device))
        self._updates += 1
        self._pending = None

    def _raise_non_finite_update(self, new_values: Sequence[torch.Tensor | None]) -> None:
        for i, (group, new) in enumerate(zip(self.param_groups, new_values, strict=True)):
            if new is not None and not bool(torch.isfinite(new).all()):
                raise NonFiniteError(
                    f"the update of parameter group {i} ({group['role']}, primitive "
                    f"{group['primitive']}) is not finite; no update was made (parameters "
                    "unchanged)"
                )

    # ------------------------------------------------------------------ state
    def _settings(self) -> dict[str, Any]:
        """Optimizer-wide settings a saved state must equal (never overridden by a load)."""
        return {
            "n_rollouts": self.n_rollouts,
            "eliteness": self.eliteness,
            "min_valid": self.min_valid,
        }

    #: settings a saved state may lack (saved before they existed); taken as this optimizer's
    _OPTIONAL_SETTINGS: ClassVar[tuple[str, ...]] = ()
    #: whether a saved state depends on which groups explore (a flat covariance or search
    #: state does); then a state whose groups with sigma > 0 differ does not load
    _FLAT_STATE: ClassVar[bool] = True

    def _saved_settings(self, extra: Mapping[str, Any]) -> dict[str, Any]:
        """The saved optimizer-wide settings, checked where a wrong value would be an error
        rather than a difference (K, eliteness); a subclass adds its own checks."""
        key = self.STATE_KEY
        saved = {k: extra.get(k, here) for k, here in self._settings().items()}
        for k, check in (
            ("n_rollouts", lambda name, v: _checks.positive_int(name, v, 2)),
            ("eliteness", _checks.positive_float),
        ):
            if k in saved:
                saved[k] = check(f"state_dict[{key!r}][{k!r}]", saved[k])
        return saved

    def _extra_state(self) -> dict[str, Any]:
        """Subclass state saved beside the counters (e.g. an adapted covariance)."""
        return {}

    def _prepare_extra_state(self, extra: Mapping[str, Any], diffs: list[str]) -> Any:
        """Check the subclass part of a saved state and return what
        :meth:`_load_extra_state` applies; append mismatches to ``diffs`` or raise
        :class:`InvalidArgumentError`. Nothing may change here."""
        return None

    def _load_extra_state(self, prepared: Any) -> None:
        """Apply what :meth:`_prepare_extra_state` returned."""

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
        sd[self.STATE_KEY] = {
            "updates": self._updates,
            "skipped_steps": self._skipped,
            "generator": self._generator.get_state(),
            **self._settings(),
            **self._extra_state(),
        }
        return sd

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        """Restore a state saved by :meth:`state_dict`; the next update equals the one an
        uninterrupted run would have made.

        Restored: the update counter, the skipped-step counter, the random generator, the
        subclass state, and per group ``sigma``, ``decay`` and ``control_cost``. The state
        must fit this optimizer: the same groups (role, primitive, dimensions, activations)
        and the same optimizer-wide settings as given to the constructor. Otherwise
        :class:`~torchdmp.exceptions.InvalidArgumentError` names every difference and
        nothing changes: the load is all or nothing.
        """
        new_groups, extra, prepared = self._validated_state(state_dict)
        generator = torch.Generator()
        generator.set_state(extra["generator"])
        for group, values in zip(self.param_groups, new_groups, strict=True):
            group.update(values)
        self._updates = int(extra["updates"])
        self._skipped = int(extra.get("skipped_steps", 0))
        self._generator = generator
        self._pending = None
        self._load_extra_state(prepared)

    def _validated_state(
        self, state_dict: Mapping[str, Any]
    ) -> tuple[list[dict[str, Any]], Mapping[str, Any], Any]:
        """Check a saved state against this optimizer; the per-group values to restore, the
        optimizer's entry, and the prepared subclass state."""
        name, key = type(self).__name__, self.STATE_KEY
        if not isinstance(state_dict, Mapping):
            raise InvalidArgumentError(
                f"state_dict must be a dict saved by {name}.state_dict, got "
                f"{type(state_dict).__name__}"
            )
        extra = state_dict.get(key)
        if not isinstance(extra, Mapping):
            raise InvalidArgumentError(
                f"state_dict has no {key!r} entry: not saved by {name}.state_dict"
            )
        saved_groups = state_dict.get("param_groups")
        if not isinstance(saved_groups, list | tuple) or not all(
            isinstance(g, Mapping) for g in saved_groups
        ):
            raise InvalidArgumentError(
                f"state_dict['param_groups'] must be a list of dicts, as saved by {name}.state_dict"
            )
        settings = self._settings()
        required = [k for k in settings if k not in self._OPTIONAL_SETTINGS]
        missing = [k for k in ("updates", "generator", *required) if k not in extra]
        if missing:
            raise InvalidArgumentError(f"state_dict[{key!r}] lacks {missing}")
        saved_settings = self._saved_settings(extra)
        _checks.positive_int(f"state_dict[{key!r}]['updates']", extra["updates"], minimum=0)
        _checks.positive_int(
            f"state_dict[{key!r}]['skipped_steps']", extra.get("skipped_steps", 0), minimum=0
        )
        try:
            torch.Generator().set_state(extra["generator"])
        except (TypeError, RuntimeError, ValueError) as err:
            raise InvalidArgumentError(
                f"state_dict[{key!r}]['generator'] is not a torch.Generator state (a uint8 "
                f"tensor from Generator.get_state()): {err}"
            ) from None
        diffs = [
            f"{k}: saved {saved_settings[k]!r}, this optimizer {here!r}"
            for k, here in settings.items()
            if saved_settings[k] != here
        ]
        if len(saved_groups) != len(self.param_groups):
            diffs.append(
                f"parameter groups: saved {len(saved_groups)}, this optimizer "
                f"{len(self.param_groups)}"
            )
        new_groups = []
        for i, (saved, group) in enumerate(zip(saved_groups, self.param_groups, strict=False)):
            where = f"state_dict parameter group {i}"
            p = group["params"][0]
            for k in ("role", "primitive"):
                if saved.get(k) != group[k]:
                    diffs.append(f"group {i} {k}: saved {saved.get(k)!r}, here {group[k]!r}")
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
            for k, check in (
                ("decay", _checks.unit_interval),
                ("control_cost", _checks.nonnegative_float),
            ):
                values[k] = check(f"{where}: {k!r}", saved.get(k, group[k]))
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
        if not diffs and self._FLAT_STATE:
            # the flat vector (and so a saved covariance) depends on which groups explore
            changed = [
                i
                for i, (v, g) in enumerate(zip(new_groups, self.param_groups, strict=True))
                if bool((v["sigma"] > 0).any()) != bool((g["sigma"] > 0).any())
            ]
            if changed:
                diffs.append(
                    f"groups {changed}: explored (sigma > 0) in one of the saved state and "
                    "this optimizer but not in the other"
                )
        prepared = self._prepare_extra_state(extra, diffs)
        if diffs:
            raise InvalidArgumentError(
                "state_dict does not fit this optimizer (nothing was loaded): " + "; ".join(diffs)
            )
        return new_groups, extra, prepared
