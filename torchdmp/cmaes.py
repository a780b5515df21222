r"""CMA-ES over all explored DMP parameters, wrapping the ``cmaes`` package.

This module is named like the package it wraps; it imports it absolutely
(``from __future__ import annotations`` and ``import cmaes`` inside functions resolve to
the top-level package, never to ``torchdmp.cmaes``).
"""

from __future__ import annotations

import copy
import io
import pickle
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import torch

from torchdmp.exceptions import InvalidArgumentError
from torchdmp.optimizer import RolloutOptimizer, RolloutResult

if TYPE_CHECKING:
    from cmaes import CMA


def _import_cma() -> type:
    try:
        from cmaes import CMA
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(
            "torchdmp.CMAES needs the 'cmaes' package: pip install 'torchdmp[sim]' "
            "(or pip install cmaes)"
        ) from err
    return CMA


def _cma_state(cma: CMA) -> dict[str, Any]:
    """Every attribute of a :class:`cmaes.CMA`, exactly, with its numpy generator's state.

    ``cmaes.CMA``'s own pickling drops the generator (an unpickled CMA draws from a fresh,
    unseeded one) and stores the covariance compressed; neither is bit-identical, so the
    state is taken from the object's attributes instead (``_rng`` replaced by
    ``RandomState.get_state()``).
    """
    state = {k: v for k, v in vars(cma).items() if k != "_rng"}
    state = copy.deepcopy(state)  # numpy arrays and numbers only
    state["_rng"] = cma._rng.get_state()
    return state


def _cma_from_state(state: dict[str, Any]) -> CMA:
    """The :class:`cmaes.CMA` that :func:`_cma_state` described (a new object)."""
    import numpy as np

    cma_class = _import_cma()
    cma = cma_class.__new__(cma_class)
    attrs = copy.deepcopy({k: v for k, v in state.items() if k != "_rng"})
    rng = np.random.RandomState()
    rng.set_state(state["_rng"])
    vars(cma).update(attrs)
    cma._rng = rng
    return cma


def _clone_cma(cma: CMA) -> CMA:
    return _cma_from_state(_cma_state(cma))


def _pack(cma: CMA) -> torch.Tensor:
    """A CMA's exact state pickled into a uint8 tensor (loads under
    ``torch.load(weights_only=True)``)."""
    data = pickle.dumps(_cma_state(cma), protocol=pickle.HIGHEST_PROTOCOL)
    return torch.frombuffer(bytearray(data), dtype=torch.uint8).clone()


def _unpack(blob: torch.Tensor) -> CMA:
    state = pickle.load(io.BytesIO(blob.detach().cpu().numpy().tobytes()))
    if not isinstance(state, dict) or "_rng" not in state:
        raise TypeError("not a pickled CMA state")
    return _cma_from_state(state)


class CMAES(RolloutOptimizer):
    r"""CMA-ES (Hansen 2016) over the flat vector of all explored parameters, population K.

    .. code-block:: text

        x = (θ_1, g_1, …, θ_D, g_D) restricted to the groups with σ > 0          (flat, n)
        initial: mean m = x, step size σ₀ = max_i σ_i, C = diag((σ_i / σ₀)²)
        for u = 0, 1, …
            x_k = CMA.ask(),  k = 1 … K        (x_k ~ N(m, σ² C); ε_k = x_k − m)
            roll out x_k                →  J_k = Σ_d [φ + Σ_t r + T_d ½ θᵀRθ]   (as PI^BB)
            CMA.tell([(x_k, J_k)])      →  m, σ, C (rank-μ and rank-one update, CSA)
            x ← m

    The search itself is the ``cmaes`` package's :class:`cmaes.CMA` (not reimplemented
    here); this class gives it PI²'s contract: the parameter groups of
    :meth:`DMPSequence.pi2_groups`, :meth:`explore` with K noisy copies, ``step`` with PI²'s
    cost contract, non-finite costs ranked last, ``min_valid`` skipping and a bit-identical
    resume. Only the initial σ of each group matters: CMA-ES adapts its own step size and
    covariance, so ``decay`` is not used. Coordinates with σ_i = 0 inside an explored group
    get a tiny variance (10⁻¹² σ₀², CMA's covariance must be positive definite) and so stay
    essentially fixed.

    The roll-out cost J_k is :meth:`~torchdmp.optimizer.RolloutOptimizer.episode_costs`,
    the same as :class:`~torchdmp.PIBB`'s. A roll-out with a non-finite cost is told to
    CMA-ES as +inf, worse than every finite one (CMA-ES uses ranks only).

    **The mean lives in CMA.** After each update the parameters are set to CMA's mean;
    parameters changed by the user between steps are an
    :class:`~torchdmp.exceptions.InvalidArgumentError` at the next sample (CMA-ES could not
    account for the move in its evolution paths).

    **Saved state.** Every attribute of the :class:`cmaes.CMA` object (mean, σ, C, evolution
    paths, generation, …) and the state of its numpy random generator are pickled into a
    uint8 tensor under ``state_dict()["cmaes"]["cma"]`` (not the object itself: ``CMA``'s
    own pickling drops its generator and compresses C, so it would not resume bit for bit;
    this relies on CMA's attributes, tested with cmaes 0.13). Such a
    tensor loads under ``torch.load(weights_only=True)`` (torch's default) as well as under
    the project's :func:`torchdmp.checkpoint.torch_load` (``weights_only=False``), and the
    next samples and updates after a load are bit-identical to an uninterrupted run.
    Loading a state unpickles it: load only states you trust, as with ``torch.load``.

    Args:
        params: parameter groups from :meth:`DMP.pi2_groups` / :meth:`DMPSequence.pi2_groups`.
        n_rollouts: K, CMA-ES's population size (at least 2).
        control_cost: default r of R = r I.
        seed: seed of the optimizer (default: drawn from torch); CMA's numpy generator is
            seeded from it.
        min_valid: fewest finite roll-outs for an update (default 2).
        decay, eliteness: accepted for a common signature; not used by CMA-ES.
    """

    STATE_KEY = "cmaes"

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
        super().__init__(
            params,
            n_rollouts,
            decay=decay,
            eliteness=eliteness,
            control_cost=control_cost,
            seed=seed,
            min_valid=min_valid,
        )
        import numpy as np

        cma_class = _import_cma()
        sigma = self._flat_sigma()  # (n,)
        sigma0 = float(sigma.max())
        ratio = torch.where(sigma > 0, sigma / sigma0, 1e-6)
        cma_seed = int(torch.randint(0, 2**31 - 1, (1,), generator=self._generator))
        self._cma: CMA = cma_class(
            mean=self._flat_parameters().numpy().copy(),
            sigma=sigma0,
            cov=np.diag(ratio.numpy() ** 2),
            population_size=self.n_rollouts,
            seed=cma_seed,
        )
        self._asked: Any = None  # (K, n) numpy, the pending solutions

    @property
    def cma(self) -> CMA:
        """The wrapped :class:`cmaes.CMA` (read it; do not call ask/tell yourself)."""
        return self._cma

    def current_sigma(self, group: dict[str, Any]) -> torch.Tensor:
        """CMA's σ √diag C of a group, per dimension (the largest over a shape group's
        basis), (n_dims,)."""
        i = next(j for j, g in enumerate(self.param_groups) if g is group)
        if i not in self._flat_groups():
            return torch.zeros_like(group["sigma"])
        cov = getattr(self._cma, "_C", None)
        step = float(getattr(self._cma, "_sigma", 0.0))
        if cov is None:  # pragma: no cover - other cmaes versions
            return group["sigma"].clone()
        std = torch.as_tensor(step * cov.diagonal() ** 0.5, dtype=torch.float64)
        part = self._unflatten(std[None])[i][0].detach().to("cpu", torch.float64)
        return part.amax(-1) if part.dim() == 2 else part

    def _draw_noise(self) -> list[torch.Tensor]:
        import numpy as np

        mean = self._cma.mean.copy()  # (n,)
        expected = self._unflatten(torch.as_tensor(mean, dtype=torch.float64)[None])
        if not all(
            torch.equal(g["params"][0].detach(), e[0])
            for i, (g, e) in enumerate(zip(self.param_groups, expected, strict=True))
            if i in self._flat_groups()
        ):
            raise InvalidArgumentError(
                "the parameters were changed outside CMAES.step (they differ from CMA-ES's "
                "mean); CMA-ES cannot account for such a move: make a new CMAES instead"
            )
        asked = np.stack([self._cma.ask() for _ in range(self.n_rollouts)])  # (K, n)
        self._asked = asked
        eps = torch.as_tensor(asked - mean[None, :], dtype=torch.float64)  # (K, n)
        return self._unflatten(eps)

    @torch.no_grad()
    def step(  # type: ignore[override]
        self,
        immediate: torch.Tensor | Sequence[torch.Tensor],
        terminal: torch.Tensor | None = None,
    ) -> CMAESResult:
        """Tell CMA-ES the costs of the pending sample and move the parameters to its mean.

        Args:
            immediate: (K, D, T) or D tensors (K, T_d) of immediate costs (no control cost).
            terminal: (K, D) terminal costs, or None.

        Returns:
            A :class:`CMAESResult`; ``weights`` are CMA-ES's recombination weights by rank
            (zero beyond the best μ and for invalid roll-outs).
        """
        costs = self._parse_step(immediate, terminal)
        per_prim, valid = self.episode_costs(costs)  # (K, D), (K,)
        total = per_prim.sum(1)  # (K,)
        sigmas = tuple(self.current_sigma(g) for g in self.param_groups)
        weights = self._rank_weights(total)  # (K,)

        def result(skipped: bool) -> CMAESResult:
            return CMAESResult(
                costs=per_prim,
                total_costs=total,
                weights=weights,
                effective_sample_size=(1.0 / (weights * weights).sum())[None],
                n_invalid=int((~valid).sum()),
                sigma=sigmas,
                skipped=skipped,
            )

        if self._skip_if_too_few(valid):
            self._asked = None
            return result(skipped=True)
        import numpy as np

        values = total.cpu().tolist()
        trial = _clone_cma(self._cma)  # tell a copy: all or nothing
        trial.tell([(np.array(x), float(v)) for x, v in zip(self._asked, values, strict=True)])
        mean = torch.as_tensor(trial.mean, dtype=torch.float64)[None]  # (1, n)
        new_flat = self._unflatten(mean)
        members = set(self._flat_groups())
        new_values = [
            new_flat[i][0] if i in members else None for i in range(len(self.param_groups))
        ]
        self._apply(new_values)
        self._cma = trial
        self._asked = None
        return result(skipped=False)

    def _rank_weights(self, total: torch.Tensor) -> torch.Tensor:
        """CMA-ES's positive recombination weights by rank of ``total`` (inf last), (K,)."""
        w = getattr(self._cma, "_weights", None)
        mu = int(getattr(self._cma, "_mu", 0))
        out = torch.zeros_like(total)
        if w is None or mu == 0:  # pragma: no cover - other cmaes versions
            return torch.full_like(total, 1.0 / total.numel())
        order = torch.argsort(total, stable=True)
        finite = torch.isfinite(total[order])
        top = torch.as_tensor(w[:mu], dtype=total.dtype)
        n = min(mu, int(finite.sum()))
        out[order[:n]] = top[:n]
        return out / out.sum()

    # ------------------------------------------------------------------ state
    def _describe(self) -> str:
        return f"n_rollouts={self.n_rollouts}, min_valid={self.min_valid}"

    def _settings(self) -> dict[str, Any]:
        return {"n_rollouts": self.n_rollouts, "min_valid": self.min_valid}

    def _extra_state(self) -> dict[str, Any]:
        return {"cma": _pack(self._cma), "dimension": int(self._cma.dim)}

    def _prepare_extra_state(self, extra: Mapping[str, Any], diffs: list[str]) -> Any:
        blob = extra.get("cma")
        if not isinstance(blob, torch.Tensor) or blob.dtype != torch.uint8:
            diffs.append("cma: the saved state holds no pickled CMA object (a uint8 tensor)")
            return None
        try:
            cma = _unpack(blob)
        except Exception as err:  # UnpicklingError, EOFError, AttributeError, ...
            diffs.append(f"cma: the saved CMA object cannot be unpickled ({type(err).__name__})")
            return None
        if not hasattr(cma, "ask") or getattr(cma, "dim", None) != self._cma.dim:
            diffs.append(
                f"cma: saved for {getattr(cma, 'dim', '?')} parameters, here {self._cma.dim}"
            )
            return None
        if getattr(cma, "population_size", None) != self.n_rollouts:
            diffs.append(
                f"cma population size: saved {getattr(cma, 'population_size', '?')}, here "
                f"{self.n_rollouts}"
            )
        return cma

    def _load_extra_state(self, prepared: Any) -> None:
        self._cma = prepared
        self._asked = None


class CMAESResult(RolloutResult):
    """What one :meth:`CMAES.step` saw and did (see
    :class:`~torchdmp.optimizer.RolloutResult`)."""
