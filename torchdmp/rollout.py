"""Results of DMP roll-outs: plain containers of batched tensors."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Rollout:
    """One DMP roll-out, batched over leading dimensions (``*batch`` = e.g. (K,)).

    Attributes:
        time: (T,) sample times t_i = i Δt, i = 0 … T−1, from the primitive's start.
        positions: (*batch, T, n_dims) x_t.
        velocities: (*batch, T, n_dims) ẋ_t.
        accelerations: (*batch, T, n_dims) ẍ_t.

        (positions, velocities, accelerations and forcing are None when the roll-out was
        asked for other outputs only, ``DMP.forward(outputs=...)``.)
        phase: (T,) s_t of Eq. 4.
        activations: (T, n_basis) Gaussian kernels w_j(s_t) of Eq. 3 (PI² uses them in Eq. 8, 11).
        basis: (T, n_basis) w_j s / Σ_k w_k: Eq. 2 without the amplitude (g − x₀).
        forcing: (*batch, T, n_dims) g_tᵀθ, the forcing term of Eq. 1.
        coupling: (*batch, T, n_dims) the coupling term (Eq. 24) that was added, or None.

    The batched fields of an uncoupled roll-out are views of time-major storage
    (T, *batch, n_dims), the layout its products write fastest: they are not contiguous for
    a batch (``.reshape`` works, ``.view`` over the batch and time dimensions does not; call
    ``.contiguous()`` where a contiguous tensor is needed).
    """

    time: torch.Tensor
    positions: torch.Tensor | None
    velocities: torch.Tensor | None
    accelerations: torch.Tensor | None
    phase: torch.Tensor
    activations: torch.Tensor
    basis: torch.Tensor
    forcing: torch.Tensor | None
    coupling: torch.Tensor | None = None

    @property
    def n_samples(self) -> int:
        """Number of time samples T."""
        return int(self.time.shape[0])


@dataclass(frozen=True)
class SequenceRollout:
    """Roll-out of a :class:`~torchdmp.DMPSequence`.

    Attributes:
        primitives: one :class:`Rollout` per primitive, in order.
        time: (ΣT_d,) times of the concatenated path, from the start of the first primitive.
        positions, velocities, accelerations: (*batch, ΣT_d, n_dims) concatenated path (None
            for an output the roll-out was not asked for).
        boundaries: index of the first sample of each primitive in the concatenated path.
    """

    primitives: tuple[Rollout, ...]
    time: torch.Tensor
    positions: torch.Tensor | None
    velocities: torch.Tensor | None
    accelerations: torch.Tensor | None
    boundaries: tuple[int, ...]

    def __len__(self) -> int:
        return len(self.primitives)

    def __getitem__(self, index: int) -> Rollout:
        return self.primitives[index]
