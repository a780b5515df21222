r"""PI^BB: the black-box counterpart of PI² (Stulp & Sigaud 2012, 2013), optionally with
covariance adaptation (PI^BB-CMA, the rule of PI²-CMA)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch

from torchdmp import _checks
from torchdmp import pi2_updates as upd
from torchdmp import reproducible as rp
from torchdmp import reproducible_linalg as rl
from torchdmp.exceptions import InvalidArgumentError
from torchdmp.optimizer import RolloutOptimizer, RolloutResult


class PIBB(RolloutOptimizer):
    r"""PI^BB: reward-weighted averaging of whole-parameter perturbations, one cost per
    roll-out.

    .. code-block:: text

        input: θ_d, g_d (d = 1 … D), K, σ (per group and dimension), γ, h, R = r I
        x = (θ_1, g_1, …, θ_D, g_D) restricted to the groups with σ > 0      (flat, n)
        for u = 0, 1, …
            sample  ε_k ~ N(0, Σ_u),  Σ_u = diag(σ γ^u)²          (constant over the roll-out)
            roll out x + ε_k                    →  costs r_{d,t,k}, φ_{d,k}
            J_k = Σ_d [φ_{d,k} + Σ_t r_{d,t,k} + T_d ½ (θ_d + ε)ᵀ R (θ_d + ε)]
            P_k = softmax_k(−h (J_k − min J) / (max J − min J))                (Eq. 9 on J)
            x ← x + Σ_k P_k ε_k                                  (Eq. 15 for all of x jointly)
            covariance_adaptation:
                Σ_{u+1} = (1 − α) Σ_u + α Σ_k P_k ε_k ε_kᵀ      (PI²-CMA, Stulp & Sigaud 2012)
                Σ_{u+1} ← S V max(Λ, λ²) Vᵀ S,  S⁻¹ Σ_{u+1} S⁻¹ = V Λ Vᵀ,  S = diag(σ)

    PI^BB (Stulp & Sigaud 2012, "Path Integral Policy Improvement with Covariance Matrix
    Adaptation"; 2013, "Robot Skill Learning: From Reinforcement Learning to Evolution
    Strategies") is PI² stripped of its per-time-step structure: no cost-to-go, no projection
    M_t, no time averaging (Eq. 7, 8, 10, 11 drop out). Each roll-out gets one cost J_k, the
    sum of ``step``'s immediate and terminal costs over **all** primitives plus the control
    cost of the perturbed θ counted at each of the T_d samples (see
    :meth:`~torchdmp.optimizer.RolloutOptimizer.episode_costs`; the same ½θᵀRθ per sample a
    noise-free evaluation sums), and the perturbations of **all** explored parameters —
    shape and goals of every primitive, every group with σ > 0 — are averaged jointly with
    the eliteness weights of Eq. 9 (h = 10 by default). It is the "optimise the whole
    sequence together" baseline of Stulp & Sigaud (2013).

    **σ** is a standard deviation per group and dimension, decayed as σ_u = σ γ^u as in
    :class:`~torchdmp.PI2`; without covariance adaptation the noise is drawn group by group
    exactly as PI² draws it, so PI² and PI^BB with one seed explore with the same first
    sample.

    **Covariance adaptation** (``covariance_adaptation=True``) replaces the σ schedule by
    the reward-weighted covariance of the samples over the flat vector x (full n × n,
    Stulp & Sigaud 2012, Eq. for Σ_new of PI²-CMA): the decay γ is then *not* used. The
    weighted covariance of K samples has rank ≤ K − 1 < n, so without a bound exploration
    would vanish in all other directions after one update; the bound keeps
    Σ ⪰ λ² diag(σ)² in the Loewner order (eigenvalues of the covariance *whitened by the
    initial σ* floored at λ², ``covariance_floor``). Whitening makes the bound scale-free:
    θ (dimensionless) and goals (metres) have σ's two orders of magnitude apart, and one
    floor in absolute units would either swamp the goals' exploration or not bound θ's.
    The default λ = 0.1 is where PI²'s usual decay γ = 0.95 ends after 45 updates
    (0.95⁴⁵ ≈ 0.1), so the adapted search never explores less than the scheduled one would
    by the end of a session. ``covariance_rate`` α < 1 mixes the old covariance in (α = 1,
    the default, is the rule above without memory). Coordinates with σ = 0 inside an
    explored group stay unexplored.

    **Reproducible.** The weights, the update, the covariance (its Cholesky factor for
    sampling, the eigendecomposition of the bound) and the reported costs use only exactly
    rounded operations and the primitives of :mod:`torchdmp.reproducible` and
    :mod:`torchdmp.reproducible_linalg`: the same bits on every CPU and thread count.

    Loop, cost contract, non-finite costs, ``min_valid`` and saved states are those of
    :class:`~torchdmp.optimizer.RolloutOptimizer` (as for :class:`~torchdmp.PI2`); the
    saved state also holds the adapted covariance, and ``covariance_adaptation``,
    ``covariance_floor`` and ``covariance_rate`` must match on load.

    Args:
        params: parameter groups from :meth:`DMP.pi2_groups` / :meth:`DMPSequence.pi2_groups`.
        n_rollouts: K, roll-outs per update (at least 2).
        decay: default γ, σ_u = σ γ^u (unused with covariance adaptation).
        eliteness: h of Eq. 9 (default 10).
        control_cost: default r of R = r I.
        seed: seed of the random generator (default: drawn from torch).
        min_valid: fewest finite roll-outs for an update (default 2).
        covariance_adaptation: adapt the full covariance (PI^BB-CMA) instead of decaying σ.
        covariance_floor: λ of the lower bound Σ ⪰ λ² diag(σ)², in (0, 1].
        covariance_rate: α of the covariance update, in (0, 1].

    Example:

        >>> import torch
        >>> from torchdmp import DMP, PIBB
        >>> dmp = DMP(1, 5, duration=0.5, start=[0.0], goal=[1.0])
        >>> opt = PIBB(dmp.pi2_groups(sigma_shape=1.0, sigma_goal=0.1), n_rollouts=8,
        ...            decay=0.9, seed=0)
        >>> for _ in range(20):
        ...     with opt.explore():
        ...         x = dmp().positions[..., 0]                  # (K, T)
        ...     opt.step((x[:, -1:] - 0.7) ** 2 * torch.ones_like(x))  # end near 0.7
        ... # doctest: +ELLIPSIS
        PIBBResult(...)
        >>> bool(abs(dmp.goal.item() - 0.7) < 0.1)
        True
    """

    STATE_KEY = "pibb"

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
        covariance_adaptation: bool = False,
        covariance_floor: float = 0.1,
        covariance_rate: float = 1.0,
    ) -> None:
        if not isinstance(covariance_adaptation, bool):
            raise InvalidArgumentError(
                f"covariance_adaptation must be True or False, got {covariance_adaptation!r}"
            )
        self.covariance_adaptation = covariance_adaptation
        self.covariance_floor = _checks.unit_interval("covariance_floor", covariance_floor)
        self.covariance_rate = _checks.unit_interval("covariance_rate", covariance_rate)
        super().__init__(
            params,
            n_rollouts,
            decay=decay,
            eliteness=eliteness,
            control_cost=control_cost,
            seed=seed,
            min_valid=min_valid,
        )
        flat_sigma = self._flat_sigma()  # (n,)
        self._active = flat_sigma > 0  # coordinates that are explored at all
        self._scale = flat_sigma[self._active]  # (m,) S = diag(σ) of the bound
        self._covariance: torch.Tensor | None = (
            torch.diag(self._scale**2) if covariance_adaptation else None
        )  # (m, m)

    # ------------------------------------------------------------------ sampling
    @property
    def covariance(self) -> torch.Tensor | None:
        """The adapted covariance (m, m) over the explored flat coordinates (float64, a
        copy), or None without covariance adaptation."""
        return None if self._covariance is None else self._covariance.clone()

    def current_sigma(self, group: dict[str, Any]) -> torch.Tensor:
        """Standard deviation per dimension of a group for the next sample, (n_dims,): σ γ^u,
        or with covariance adaptation √diag Σ (the largest over a shape group's basis)."""
        if self._covariance is None:
            return super().current_sigma(group)
        i = next(j for j, g in enumerate(self.param_groups) if g is group)
        std = torch.zeros(int(self._active.numel()), dtype=torch.float64)
        std[self._active] = rp.sqrt(self._covariance.diagonal())
        part = self._unflatten(std[None])[i][0].detach().to("cpu", torch.float64)
        return part.amax(-1) if part.dim() == 2 else part

    def _draw_noise(self) -> list[torch.Tensor]:
        k = self.n_rollouts
        if self._covariance is None:
            noise = []
            for group in self.param_groups:
                p = group["params"][0]
                sigma = self.current_sigma(group)
                if bool((sigma > 0).any()):  # drawn in the parameter's dtype, as PI2 does
                    eps = torch.randn((k, *p.shape), generator=self._generator, dtype=p.dtype)
                    sigma = sigma.to(p.dtype)
                    eps = eps.mul_(sigma[:, None] if group["role"] == "shape" else sigma)
                else:
                    eps = torch.zeros((k, *p.shape), dtype=p.dtype)
                noise.append(eps.to(device=p.device))
            return noise
        m = self._covariance.shape[0]
        z = torch.randn((k, m), generator=self._generator, dtype=torch.float64)  # (K, m)
        chol = rl.cholesky(self._covariance)  # (m, m), Σ = L Lᵀ
        flat = torch.zeros((k, int(self._active.numel())), dtype=torch.float64)  # (K, n)
        flat[:, self._active] = rp.matmul(z, chol.T)  # (K, m): ε_k = L z_k, row by row
        return self._unflatten(flat)

    # ------------------------------------------------------------------ update
    @torch.no_grad()
    def step(  # type: ignore[override]
        self,
        immediate: torch.Tensor | Sequence[torch.Tensor],
        terminal: torch.Tensor | None = None,
    ) -> PIBBResult:
        """Update all explored parameters jointly from the costs of the pending sample.

        Args:
            immediate: (K, D, T) or D tensors (K, T_d) of immediate costs (no control cost).
            terminal: (K, D) terminal costs, or None.

        Returns:
            A :class:`PIBBResult` with the per-roll-out costs and weights.
        """
        costs = self._parse_step(immediate, terminal)
        per_prim, valid = self.episode_costs(costs)  # (K, D), (K,)
        total = rp.fsum(per_prim, 1)  # (K,)
        weights = upd.eliteness_weights(total, self.eliteness, valid)  # (K,) Eq. 9
        sigmas = tuple(self.current_sigma(g) for g in self.param_groups)

        def result(skipped: bool) -> PIBBResult:
            return PIBBResult(
                costs=per_prim,
                total_costs=total,
                weights=weights,
                effective_sample_size=upd.effective_sample_size(weights)[None],
                n_invalid=int((~valid).sum()),
                sigma=sigmas,
                skipped=skipped,
            )

        if self._skip_if_too_few(valid):
            return result(skipped=True)
        assert self._pending is not None
        eps = self._flatten(self._pending)  # (K, n)
        delta = rp.fsum(weights[:, None] * eps, 0)  # (n,)  Σ_k P_k ε_k
        current = self._flat_parameters().to(delta.device)
        new_flat = self._unflatten((current + delta)[None])
        members = set(self._flat_groups())
        new_values = [
            new_flat[i][0] if i in members else None for i in range(len(self.param_groups))
        ]
        new_covariance = None
        if self._covariance is not None:
            e = eps[:, self._active.to(eps.device)].cpu()  # (K, m)
            sample_cov = rp.matmul((weights.cpu()[:, None] * e).T, e)  # (m, m) Σ_k P_k ε_k ε_kᵀ
            mixed = (
                1.0 - self.covariance_rate
            ) * self._covariance + self.covariance_rate * sample_cov
            new_covariance = bounded_covariance(mixed, self._scale, self.covariance_floor)
        self._apply(new_values)
        if new_covariance is not None:
            self._covariance = new_covariance
        return result(skipped=False)

    # ------------------------------------------------------------------ state
    def _describe(self) -> str:
        ca = (
            f", covariance_adaptation=True, covariance_floor={self.covariance_floor:.4g}, "
            f"covariance_rate={self.covariance_rate:.4g}"
            if self.covariance_adaptation
            else ""
        )
        return super()._describe() + ca

    def _settings(self) -> dict[str, Any]:
        return {
            **super()._settings(),
            "covariance_adaptation": self.covariance_adaptation,
            "covariance_floor": self.covariance_floor,
            "covariance_rate": self.covariance_rate,
        }

    def _extra_state(self) -> dict[str, Any]:
        return {"covariance": None if self._covariance is None else self._covariance.clone()}

    def _prepare_extra_state(self, extra: Mapping[str, Any], diffs: list[str]) -> Any:
        cov = extra.get("covariance")
        if self._covariance is None:
            return None
        m = self._covariance.shape[0]
        if not isinstance(cov, torch.Tensor) or tuple(cov.shape) != (m, m):
            got = tuple(cov.shape) if isinstance(cov, torch.Tensor) else cov
            diffs.append(f"covariance: saved {got}, here ({m}, {m})")
            return None
        cov = cov.detach().to("cpu", torch.float64).clone()
        if not bool(torch.isfinite(cov).all()):
            diffs.append("covariance: saved one is not finite")
        return cov

    def _load_extra_state(self, prepared: Any) -> None:
        if prepared is not None:
            self._covariance = prepared


class PIBBResult(RolloutResult):
    """What one :meth:`PIBB.step` saw and did (see
    :class:`~torchdmp.optimizer.RolloutResult`; ``weights`` are Eq. 9's P_k on J_k)."""


def bounded_covariance(cov: torch.Tensor, scale: torch.Tensor, floor: float) -> torch.Tensor:
    """The covariance made symmetric and bounded below: Σ ⪰ λ² diag(s)².

    With S = diag(s), S⁻¹ Σ S⁻¹ = V Λ Vᵀ (symmetrised first), the result is
    S V max(Λ, λ²) Vᵀ S: symmetric, positive definite, and every eigenvalue of the whitened
    covariance at least λ². The eigendecomposition is :func:`~torchdmp.reproducible_linalg.eigh`
    and the product :func:`~torchdmp.reproducible_linalg.bmm`: the same bits everywhere, each
    matrix of a batch independent of the others.

    Args:
        cov: (…, m, m) covariance estimates (e.g. Σ_k P_k ε_k ε_kᵀ).
        scale: (…, m) s > 0, the initial standard deviation of each coordinate.
        floor: λ > 0.

    Returns:
        (…, m, m) float64.
    """
    cov = cov.to(torch.float64)
    inv = 1.0 / scale.to(torch.float64)  # (…, m)
    white = cov * inv[..., :, None] * inv[..., None, :]  # (…, m, m) S⁻¹ Σ S⁻¹
    values, vectors = rl.eigh(white)  # (…, m), (…, m, m); symmetrises first
    values = values.clamp_min(floor**2)
    bounded = rl.bmm(vectors * values[..., None, :], vectors.mT)  # (…, m, m) V Λ Vᵀ
    bounded = bounded * scale[..., :, None] * scale[..., None, :]  # S V Λ Vᵀ S
    return 0.5 * (bounded + bounded.mT)  # exactly symmetric
