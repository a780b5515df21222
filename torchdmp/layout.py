"""A flat vector view of the parameters a task's PI² groups explore.

Black-box optimisers (CMA-ES, a gymnasium agent, a network's output layer) work on one flat
vector; a :class:`~torchdmp.DMPSequence` keeps θ_d (n_dims, n_basis) and g_d (n_dims,) per
primitive. :class:`ParameterLayout` maps between the two for the entries a task *learns*:
those whose exploration σ in the task's PI² groups is > 0 (e.g. the via-point task learns
all of θ₁, θ₂ and the subgoal g₁, not the final goal g₂; pick-and-place learns only the
position dimensions, not the hand posture). Every other entry keeps the value it had when
the layout was made.

Layout: the groups in their order (for :meth:`DMPSequence.pi2_groups`: θ₁, g₁, θ₂, g₂, …),
each contributing its learned entries in row-major order (θ: dimension-major, then basis
function; g: dimension). :attr:`ParameterLayout.slices` names the block of each group,
e.g. ``{"theta_1": slice(0, 30), "goal_1": slice(30, 33), "theta_2": slice(33, 63)}``.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import torch
from torch import nn

from torchdmp.exceptions import InvalidArgumentError


@dataclass(frozen=True)
class _Block:
    name: str  # "theta_1", "goal_1", … (primitive numbered from 1)
    parameter_name: str  # its name in the module, e.g. "primitives.0.theta"
    parameter: nn.Parameter
    index: torch.Tensor  # (n_block,) positions in the flattened parameter
    scale: torch.Tensor  # (n_block,) the exploration σ of each entry
    base: torch.Tensor  # the parameter's value when the layout was made


class ParameterLayout:
    """The learned entries of a module's PI² groups as one flat vector of length ``size``.

    Args:
        module: the module that owns the groups' parameters (e.g. a DMPSequence).
        groups: PI² parameter groups (dicts with ``params``, ``role``, ``primitive`` and
            ``sigma``), e.g. from a task's ``pi2_groups``. Each must hold one parameter of
            ``module``; its entries with σ > 0 are in the layout.

    Attributes:
        size: length n of the flat vector.
        slices: block name → slice of the flat vector.
        initial: (n,) float64 values of the entries when the layout was made.
        scale: (n,) float64 exploration σ of each entry (the task's scale of a step).
    """

    def __init__(self, module: nn.Module, groups: Sequence[dict]) -> None:
        names = {id(p): n for n, p in module.named_parameters()}
        blocks: list[_Block] = []
        for i, group in enumerate(groups):
            params = list(group.get("params", []))
            if len(params) != 1 or id(params[0]) not in names:
                raise InvalidArgumentError(
                    f"groups[{i}] must hold exactly one parameter of module, got "
                    f"{len(params)} parameter(s) (or one the module does not own)"
                )
            p = params[0]
            role = group.get("role")
            if role not in ("shape", "goal"):
                raise InvalidArgumentError(f"groups[{i}]['role'] must be 'shape' or 'goal'")
            n_dims = p.shape[0]
            sigma = torch.as_tensor(group.get("sigma", 0.0), dtype=torch.float64)
            sigma = sigma.expand(n_dims) if sigma.dim() == 0 else sigma
            if sigma.shape != (n_dims,):
                raise InvalidArgumentError(
                    f"groups[{i}]['sigma'] must be a number or {n_dims} numbers, got "
                    f"shape {tuple(sigma.shape)}"
                )
            per_entry = sigma[:, None].expand(p.shape) if role == "shape" else sigma
            flat_sigma = per_entry.reshape(-1)
            index = torch.nonzero(flat_sigma > 0).flatten()
            if index.numel() == 0:
                continue
            kind = "theta" if role == "shape" else "goal"
            blocks.append(
                _Block(
                    name=f"{kind}_{int(group.get('primitive', 0)) + 1}",
                    parameter_name=names[id(p)],
                    parameter=p,
                    index=index.to(p.device),
                    scale=flat_sigma[index],
                    base=p.detach().clone(),
                )
            )
        if not blocks:
            raise InvalidArgumentError("groups explore no entry (every sigma is 0)")
        self._blocks = blocks
        self.slices: dict[str, slice] = {}
        start = 0
        for b in blocks:
            self.slices[b.name] = slice(start, start + b.index.numel())
            start += b.index.numel()
        self.size = start
        self.initial = torch.cat(
            [b.base.reshape(-1)[b.index].to(torch.float64).cpu() for b in blocks]
        )  # (n,)
        self.scale = torch.cat([b.scale for b in blocks])  # (n,)

    def __repr__(self) -> str:
        parts = ", ".join(f"{n}: {s.stop - s.start}" for n, s in self.slices.items())
        return f"ParameterLayout(size={self.size}; {parts})"

    def _check(self, flat: torch.Tensor) -> torch.Tensor:
        if not isinstance(flat, torch.Tensor):
            raise InvalidArgumentError(f"flat must be a tensor, got {type(flat).__name__}")
        if flat.dim() not in (1, 2) or flat.shape[-1] != self.size:
            raise InvalidArgumentError(
                f"flat must have shape ({self.size},) or (N, {self.size}), got {tuple(flat.shape)}"
            )
        if not bool(torch.isfinite(flat.detach()).all()):
            raise InvalidArgumentError("flat contains NaN or inf")
        return flat

    def tensors(self, flat: torch.Tensor) -> dict[str, torch.Tensor]:
        """The full parameters for a flat vector, differentiable with respect to it.

        Args:
            flat: (n,) or (N, n) values of the learned entries.

        Returns:
            parameter name → (*shape) or (N, *shape) tensor (entries outside the layout at
            their values when the layout was made), for
            :func:`torch.func.functional_call`.
        """
        flat = self._check(flat)
        batch = flat.shape[:-1]
        out = {}
        for b in self._blocks:
            values = flat[..., self.slices[b.name]].to(b.base.dtype)
            base = b.base.reshape(-1).expand(*batch, -1)
            full = base.index_copy(-1, b.index, values)
            out[b.parameter_name] = full.reshape(*batch, *b.base.shape)
        return out

    def flatten(self) -> torch.Tensor:
        """The current learned entries of the module's (unbatched) parameters, (n,) float64."""
        parts = []
        for b in self._blocks:
            p = b.parameter.detach()
            if p.shape != b.base.shape:
                raise InvalidArgumentError(
                    f"{b.parameter_name} is batched {tuple(p.shape)}; flatten() reads the "
                    "unbatched policy"
                )
            parts.append(p.reshape(-1)[b.index].to(torch.float64).cpu())
        return torch.cat(parts)

    @torch.no_grad()
    def write(self, flat: torch.Tensor) -> None:
        """Set the module's parameters (unbatched) from a (n,) flat vector."""
        if flat.dim() != 1:
            raise InvalidArgumentError(f"flat must have shape ({self.size},), got {flat.shape}")
        for b in self._blocks:
            b.parameter.data = self.tensors(flat.to(b.base.device))[b.parameter_name].clone()

    @contextmanager
    def assigned(self, flat: torch.Tensor) -> Iterator[None]:
        """Context in which the parameters hold the values of ``flat``, batched for (N, n).

        Like ``PI2.explore()``: the unchanged module (and any task code that reads its
        parameters, e.g. a simulator's) rolls out all N at once; the parameters' own values
        are restored on exit, also when the body raises.
        """
        values = self.tensors(flat.detach())
        saved = [(b.parameter, b.parameter.data) for b in self._blocks]
        try:
            for b in self._blocks:
                b.parameter.data = values[b.parameter_name]
            yield
        finally:
            for p, data in saved:
                p.data = data
