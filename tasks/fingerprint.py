"""A task's fingerprint: one short hash of a fixed set of roll-outs, simulations and costs.

Two installations that print the same fingerprint compute the same bits for the task's
initial policy and for seeded noisy batches of several sizes, through the whole result path
(roll-out, joint mapping and simulation where the task has them, costs, one PI² update per
batch). The README quotes the fingerprint of each command's defaults.

On the way, the noise-free policy is evaluated alone and as the last member of each batch;
a policy whose costs depend on the batch it is in raises :class:`BatchDependenceError`
(the fingerprint would then still be well defined, but learning curves would not be).
"""

from __future__ import annotations

import hashlib
import math
import struct
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from torchdmp import PI2
from torchdmp.exceptions import TorchDMPError

#: the batch sizes K of the noisy batches (each rolled out with the noise-free policy as its
#: member K + 1)
BATCH_SIZES = (2, 4)


class BatchDependenceError(TorchDMPError):
    """A policy's costs differ between evaluations in batches of different sizes."""


@dataclass(frozen=True)
class Fingerprint:
    """The hash (16 hex digits of a SHA-256) and what it covers."""

    digest: str
    rollouts: int
    batch_sizes: tuple[int, ...]
    seconds: float

    def line(self) -> str:
        sizes = ", ".join(str(k + 1) for k in self.batch_sizes)
        return (
            f"fingerprint {self.digest} ({self.rollouts} roll-outs: the initial policy alone "
            f"and in batches of {sizes}, with one PI² update each; {self.seconds:.1f} s)"
        )


def _tensors(value: Any) -> Iterable[torch.Tensor]:
    """The tensors in a cost structure: a tensor, None, or a list/tuple of them."""
    if value is None:
        return
    if isinstance(value, torch.Tensor):
        yield value
        return
    for item in value:
        yield from _tensors(item)


def _first(value: Any, k: int) -> Any:
    """The first ``k`` roll-outs of a cost structure (a tensor or a list of tensors)."""
    if value is None:
        return None
    if isinstance(value, torch.Tensor):
        return value[:k]
    return [_first(v, k) for v in value]


def _member(value: Any, index: int) -> list[torch.Tensor]:
    """Roll-out ``index`` of each tensor of a cost structure."""
    return [t[index] for t in _tensors(value)]


class _Hash:
    def __init__(self) -> None:
        self._h = hashlib.sha256()

    def tensors(self, values: Iterable[torch.Tensor]) -> None:
        for t in values:
            t = t.detach().to("cpu", torch.float64).contiguous()
            self._h.update(struct.pack("<q", t.numel()))
            self._h.update(t.numpy().tobytes())

    def metrics(self, metrics: Mapping[str, float]) -> None:
        for key in sorted(metrics):
            value = float(metrics[key])
            self._h.update(key.encode())
            self._h.update(struct.pack("<d", 0.0 if math.isnan(value) else value))
            self._h.update(b"n" if math.isnan(value) else b"v")

    def hexdigest(self) -> str:
        return self._h.hexdigest()[:16]


def _same(a: Sequence[torch.Tensor], b: Sequence[torch.Tensor]) -> bool:
    if len(a) != len(b):
        return False
    pairs = zip(a, b, strict=True)
    return all(torch.equal(x.detach().nan_to_num(), y.detach().nan_to_num()) for x, y in pairs)


def _same_metrics(a: Mapping[str, float], b: Mapping[str, float]) -> bool:
    def key(v: float) -> tuple[bool, float]:
        return (math.isnan(v), 0.0 if math.isnan(v) else v)

    return a.keys() == b.keys() and all(key(a[n]) == key(b[n]) for n in a)


def fingerprint(
    task: Any,
    *,
    batch_sizes: Sequence[int] = BATCH_SIZES,
    strategy: str = "hierarchical",
    seed: int = 0,
) -> Fingerprint:
    """Hash the task's result path: parameters, roll-out costs, evaluation metrics, updates.

    For the initial policy: its parameters and its evaluation (``task.evaluate``). Then for
    each K in ``batch_sizes``: a PI² optimizer of the task's groups (``strategy``, seeded with
    ``seed + K``) explores K noisy copies plus the noise-free policy as member K + 1; the
    costs of all K + 1 roll-outs are hashed, the noise-free member's costs are compared with
    those it had in the other batches, and the update of the first K is hashed too.

    Raises:
        BatchDependenceError: the noise-free policy's costs or metrics differ between
            batches, or from its evaluation alone.
    """
    start = time.perf_counter()
    h = _Hash()
    sequence = task.make_sequence()
    h.tensors(sequence.state_dict().values())
    alone = task.evaluate(sequence)
    h.metrics(alone)
    in_batch = bool(getattr(task, "evaluate_in_batch", False))
    reference: list[torch.Tensor] | None = None
    rollouts = 1
    for k in batch_sizes:
        policy = task.make_sequence()
        opt = PI2(
            task.pi2_groups(policy), n_rollouts=k, strategy=strategy, decay=0.95, seed=seed + k
        )
        with opt.explore(include_mean=True):
            if in_batch:
                immediate, terminal, metrics = task.rollout_costs_with_evaluation(policy)
                if not _same_metrics(metrics, alone):
                    raise BatchDependenceError(
                        f"the noise-free policy's evaluation as member {k + 1} of a batch of "
                        f"{k + 1} differs from its evaluation alone"
                    )
                h.metrics(metrics)
                mean_costs = None
            else:
                immediate, terminal = task.rollout_costs(policy)
                mean_costs = _member(immediate, k) + _member(terminal, k)
                immediate, terminal = _first(immediate, k), _first(terminal, k)
        rollouts += k + 1
        h.tensors(_tensors(immediate))
        h.tensors(_tensors(terminal))
        if mean_costs is not None:
            h.tensors(mean_costs)
            if reference is None:
                reference = mean_costs
            elif not _same(reference, mean_costs):
                raise BatchDependenceError(
                    f"the noise-free policy's costs as member {k + 1} of a batch of {k + 1} "
                    f"differ from those it had as the last member of a batch of "
                    f"{batch_sizes[0] + 1}"
                )
        opt.step(immediate, terminal)
        h.tensors(policy.state_dict().values())
    return Fingerprint(h.hexdigest(), rollouts, tuple(batch_sizes), time.perf_counter() - start)
