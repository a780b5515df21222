"""PI² (Policy Improvement with Path Integrals) as a ``torch.optim.Optimizer``."""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch.optim import Optimizer

from torchdmp import _checks
from torchdmp import pi2_updates as upd
from torchdmp.exceptions import ExplorationError, InvalidArgumentError, NonFiniteError

Strategy = Literal["shape", "goal", "greedy", "hierarchical"]

#: strategy → (explore shape, explore goals, which cost weights the goal of primitive d)
STRATEGIES: dict[str, tuple[bool, bool, str]] = {
    "shape": (True, False, "local"),
    "goal": (False, True, "local"),
    "greedy": (True, True, "local"),
    "hierarchical": (True, True, "subsequent"),
}


@dataclass(frozen=True)
class PI2Result:
    """What one :meth:`PI2.step` saw and did.

    Attributes:
        costs: (K, D) cost of each roll-out and primitive, S(τ_0,d,k) including control cost.
        total_costs: (K,) cost of each roll-out over the whole sequence.
        weights: (K, D) probabilities P(τ_0,d,k) of Eq. 9 at t = 0 per primitive.
        goal_weights: (K, D) probabilities used for the goal of each primitive (Eq. 14 or 21).
        effective_sample_size: (D,) 1/Σ_k P², of the t = 0 weights.
        n_invalid: roll-outs with a non-finite cost (given weight 0).
        sigma: exploration standard deviation of each parameter group during this sample.
    """

    costs: torch.Tensor
    total_costs: torch.Tensor
    weights: torch.Tensor
    goal_weights: torch.Tensor
    effective_sample_size: torch.Tensor
    n_invalid: int
    sigma: tuple[torch.Tensor, ...]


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
    update (it counts as worse than all finite ones); if no roll-out is finite,
    :class:`~torchdmp.exceptions.NonFiniteError` is raised and nothing changes. A step
    whose update would make a parameter non-finite raises the same error, parameters intact.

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
        seed: seed of the optimizer's own random generator (default: drawn from torch).

    Example:
        >>> seq = DMPSequence([DMP(3, goal=[0.5, 0.5, 0.0]), DMP(3, goal=[1.0, 0.0, 0.0])])
        >>> opt = PI2(seq.pi2_groups(sigma_shape=1.0, sigma_goal=[0.02, 0.0]),
        ...           n_rollouts=8, strategy="hierarchical", decay=0.95, seed=0)
        >>> for update in range(40):
        ...     with opt.explore():
        ...         rollout = seq()                     # (K, T, 3) per primitive
        ...     immediate = task_cost(rollout)          # (K, 2, T)
        ...     opt.step(immediate)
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
    ) -> None:
        self.n_rollouts = _checks.positive_int("n_rollouts", n_rollouts, minimum=2)
        if strategy not in STRATEGIES:
            raise InvalidArgumentError(
                f"strategy must be one of {sorted(STRATEGIES)}, got {strategy!r}"
            )
        self.strategy: Strategy = strategy
        self.eliteness = _checks.positive_float("eliteness", eliteness)
        decay = _checks.positive_float("decay", decay)
        if decay > 1.0:
            raise InvalidArgumentError(f"decay must be in (0, 1], got {decay}")
        defaults = {
            "decay": decay,
            "control_cost": _checks.nonnegative_float("control_cost", control_cost),
        }
        self._generator = torch.Generator()
        self._generator.manual_seed(int(torch.seed() if seed is None else seed))
        self._updates = 0
        self._pending: list[torch.Tensor] | None = None
        self._exploring = False
        super().__init__(params, defaults)

    # ------------------------------------------------------------------ groups
    def add_param_group(self, param_group: dict[str, Any]) -> None:
        """Add a group after checking its keys (see the class docstring)."""
        group = dict(param_group)
        params = group["params"]
        params = [params] if isinstance(params, torch.Tensor) else list(params)
        if len(params) != 1:
            raise InvalidArgumentError(
                f"each PI2 parameter group must hold exactly one parameter, got {len(params)}"
            )
        p = params[0]
        role = group.get("role")
        if role not in ("shape", "goal"):
            raise InvalidArgumentError(f"group 'role' must be 'shape' or 'goal', got {role!r}")
        primitive = group.get("primitive", 0)
        if isinstance(primitive, bool) or not isinstance(primitive, int) or primitive < 0:
            raise InvalidArgumentError(f"group 'primitive' must be an int >= 0, got {primitive!r}")
        if role == "shape":
            if p.dim() != 2:
                raise InvalidArgumentError(
                    f"a shape parameter must have shape (n_dims, n_basis), got {tuple(p.shape)}"
                )
            act = group.get("activations")
            if not isinstance(act, torch.Tensor) or act.dim() != 2 or act.shape[1] != p.shape[1]:
                raise InvalidArgumentError(
                    f"shape group 'activations' must be a (T, {p.shape[1]}) tensor, got "
                    f"{getattr(act, 'shape', type(act).__name__)}"
                )
            if act.device != p.device:
                raise InvalidArgumentError(
                    f"shape group 'activations' is on {act.device}, parameter on {p.device}"
                )
        elif p.dim() != 1:
            raise InvalidArgumentError(
                f"a goal parameter must have shape (n_dims,), got {tuple(p.shape)}"
            )
        sigma = group.get("sigma", 0.0)
        group["sigma"] = self._sigma_tensor(sigma, p.shape[0])
        for key in ("decay", "control_cost"):
            if key in group:
                _checks.nonnegative_float(f"group '{key}'", group[key])
        group["params"] = params
        super().add_param_group(group)

    @staticmethod
    def _sigma_tensor(sigma: Any, n_dims: int) -> torch.Tensor:
        try:
            s = torch.as_tensor(sigma, dtype=torch.float64).detach().cpu().clone()
        except (TypeError, ValueError, RuntimeError) as err:
            raise InvalidArgumentError(f"group 'sigma' must be numeric, got {sigma!r}") from err
        if s.dim() == 0:
            s = s.expand(n_dims).clone()
        if s.shape != (n_dims,):
            raise InvalidArgumentError(
                f"group 'sigma' must be a number or have shape ({n_dims},), got {tuple(s.shape)}"
            )
        if not bool(torch.isfinite(s).all()) or bool((s < 0).any()):
            raise InvalidArgumentError(f"group 'sigma' must be finite and >= 0, got {s.tolist()}")
        return s

    @property
    def updates(self) -> int:
        """Number of updates u applied so far (the exponent of the decay γ^u)."""
        return self._updates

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
        """
        self._check_parameters()
        noise = []
        for group in self.param_groups:
            p = group["params"][0]
            sigma = self.current_sigma(group)
            if bool((sigma > 0).any()):
                eps = torch.randn(
                    (self.n_rollouts, *p.shape), generator=self._generator, dtype=torch.float64
                )
                eps = eps * (sigma[:, None] if group["role"] == "shape" else sigma)
            else:
                eps = torch.zeros((self.n_rollouts, *p.shape), dtype=torch.float64)
            noise.append(eps.to(dtype=p.dtype, device=p.device))
        self._pending = noise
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

        Yields the noise (one (K, *shape) tensor per group). The parameters' own values are
        restored on exit, also when the body raises.
        """
        if self._exploring:
            raise ExplorationError("explore() is already active; nested exploration is not allowed")
        noise = self.sample()
        saved = []
        self._exploring = True
        try:
            for group, eps in zip(self.param_groups, noise, strict=True):
                p = group["params"][0]
                saved.append((p, p.data))
                if include_mean:
                    eps = torch.cat([eps, torch.zeros_like(eps[:1])])
                p.data = p.data + eps
            yield noise
        finally:
            for p, data in saved:
                p.data = data
            self._exploring = False

    # ------------------------------------------------------------------ update
    @torch.no_grad()
    def step(  # type: ignore[override]
        self,
        immediate: torch.Tensor | Sequence[torch.Tensor],
        terminal: torch.Tensor | None = None,
    ) -> PI2Result:
        """Update θ and g from the costs of the pending sample (see the cost contract above).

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
        n_prims = 1 + max(g["primitive"] for g in self.param_groups)
        device = self.param_groups[0]["params"][0].device
        imm, term = self._parse_costs(immediate, terminal, n_prims, device)
        valid = torch.stack(
            [torch.isfinite(c).all(-1) for c in imm] + [torch.isfinite(term).all(-1)]
        ).all(0)  # (K,)
        if not bool(valid.any()):
            raise NonFiniteError(
                "every roll-out has a non-finite cost; no update was made (parameters unchanged)"
            )
        imm = [torch.where(valid[:, None], c, 0.0) for c in imm]
        term = torch.where(valid[:, None], term, 0.0)

        shape_groups = {
            g["primitive"]: (i, g) for i, g in enumerate(self.param_groups) if g["role"] == "shape"
        }
        cost_to_go, weights = [], []
        coefficients: dict[int, torch.Tensor] = {}
        for d in range(n_prims):
            control = None
            if d in shape_groups:
                i, g = shape_groups[d]
                act = g["activations"].to(torch.float64)
                if act.shape[0] != imm[d].shape[1]:
                    raise InvalidArgumentError(
                        f"immediate costs of primitive {d} have {imm[d].shape[1]} time steps, "
                        f"but its shape group's activations have {act.shape[0]}"
                    )
                eps = self._pending[i].to(torch.float64)
                coefficients[d] = upd.projected_noise_coefficients(eps, act)  # (K, D, T)
                if g["control_cost"] > 0:
                    theta = g["params"][0].detach().to(torch.float64)
                    control = upd.control_cost(
                        theta, eps, act, g["control_cost"], coefficients=coefficients[d]
                    )
            s = upd.cost_to_go(imm[d], term[:, d], control)  # (K, T_d)
            cost_to_go.append(s)
            weights.append(upd.eliteness_weights(s, self.eliteness, valid))
        totals = torch.stack([s[:, 0] for s in cost_to_go], dim=1)  # (K, D)
        totals = torch.where(valid[:, None], totals, torch.inf)
        _, _, goal_cost = STRATEGIES[self.strategy]
        if goal_cost == "subsequent":
            goal_costs = upd.subsequent_costs(torch.where(valid[:, None], totals, 0.0))
            goal_w = upd.eliteness_weights(goal_costs, self.eliteness, valid)
        else:
            goal_w = torch.stack([w[:, 0] for w in weights], dim=1)

        new_values = []
        for i, group in enumerate(self.param_groups):
            p = group["params"][0]
            if not self._explored(group):
                new_values.append(None)
                continue
            d = group["primitive"]
            eps = self._pending[i].to(torch.float64)
            if group["role"] == "shape":
                act = group["activations"].to(torch.float64)
                delta = upd.shape_update(weights[d], eps, act, coefficients=coefficients[d])
            else:
                delta = upd.goal_update(goal_w[:, d], eps)
            new = p.detach() + delta.to(p.dtype)
            if not bool(torch.isfinite(new).all()):
                raise NonFiniteError(
                    f"the update of parameter group {i} ({group['role']}, primitive {d}) is not "
                    "finite; no update was made (parameters unchanged)"
                )
            new_values.append(new)
        sigmas = tuple(self.current_sigma(g) for g in self.param_groups)
        for group, new in zip(self.param_groups, new_values, strict=True):
            if new is not None:
                group["params"][0].copy_(new)
        self._updates += 1
        self._pending = None
        w0 = torch.stack([w[:, 0] for w in weights], dim=1)
        return PI2Result(
            costs=totals,
            total_costs=totals.sum(1),
            weights=w0,
            goal_weights=goal_w,
            effective_sample_size=upd.effective_sample_size(w0),
            n_invalid=int((~valid).sum()),
            sigma=sigmas,
        )

    def _check_parameters(self) -> None:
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
            term = self._cost_tensor("terminal", terminal, device)
        return out, term

    @staticmethod
    def _cost_tensor(name: str, c: torch.Tensor, device: torch.device) -> torch.Tensor:
        if not c.is_floating_point():
            raise InvalidArgumentError(f"{name} costs must be a floating tensor, got {c.dtype}")
        if c.device != device:
            raise InvalidArgumentError(
                f"{name} costs are on device {c.device}, parameters on device {device}"
            )
        return c.detach().to(torch.float64)

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Optimizer state including the random generator, the update counter and settings.

        A pending (unconsumed) sample is not saved; save after :meth:`step`.
        """
        sd = super().state_dict()
        sd["pi2"] = {
            "updates": self._updates,
            "generator": self._generator.get_state(),
            "n_rollouts": self.n_rollouts,
            "strategy": self.strategy,
            "eliteness": self.eliteness,
        }
        return sd

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore a state saved by :meth:`state_dict`; the next update equals the one an
        uninterrupted run would have made."""
        sd = dict(state_dict)
        extra = sd.pop("pi2", None)
        if extra is None:
            raise InvalidArgumentError("state_dict has no 'pi2' entry: not saved by PI2.state_dict")
        super().load_state_dict(sd)
        self._updates = int(extra["updates"])
        self._generator.set_state(extra["generator"])
        self.n_rollouts = int(extra["n_rollouts"])
        self.strategy = extra["strategy"]
        self.eliteness = float(extra["eliteness"])
        self._pending = None
