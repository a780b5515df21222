"""Resumable PI² learning sessions with TensorBoard logging, shared by the reproductions.

A session is one learning run (one strategy, one seed). After every update its whole state
(policy, optimizer with its random generator, learning curve) is written atomically to
``checkpoint.pt``; a session killed at any moment and started again continues from its last
completed update and ends exactly as an uninterrupted one.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Protocol

import torch

from torchdmp import PI2, DMPSequence
from torchdmp.checkpoint import atomic_torch_save, torch_load
from torchdmp.exceptions import NonFiniteError


class ConfigMixin:
    """``to_dict`` and ``replace`` for the tasks' configuration dataclasses."""

    def to_dict(self) -> dict:
        """JSON-friendly settings (what TensorBoard logs as hyper-parameters)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}  # type: ignore[arg-type]

    def replace(self, **changes):
        """A copy with some settings changed (validated again by ``__post_init__``)."""
        return type(self)(**{**asdict(self), **changes})  # type: ignore[call-overload]


class LearningTask(Protocol):
    """What the runner needs from a task.

    A task whose roll-outs cost about the same for one as for K + 1 (a simulator) sets
    ``evaluate_in_batch = True`` and implements :meth:`rollout_costs_with_evaluation`: the
    noise-free policy is then evaluated as the last member of each exploration batch.
    """

    evaluate_in_batch: bool

    def make_sequence(self) -> DMPSequence:
        """The initial policy."""

    def pi2_groups(self, sequence: DMPSequence) -> list[dict]:
        """Parameter groups for PI² (exploration σ, control cost)."""

    def rollout_costs(self, sequence: DMPSequence) -> tuple[Any, torch.Tensor | None]:
        """Roll out the (noisy, batched) sequence: immediate (K, D, T) and terminal costs."""

    def rollout_costs_with_evaluation(
        self, sequence: DMPSequence
    ) -> tuple[Any, torch.Tensor | None, dict[str, float]]:
        """Like :meth:`rollout_costs` for a batch of K + 1 whose last member is the
        noise-free policy: costs of the first K, and the evaluation metrics of the last."""

    def evaluate(self, sequence: DMPSequence) -> dict[str, float]:
        """Noise-free evaluation metrics, including ``"total"``."""

    def figure(self, sequence: DMPSequence, title: str) -> Any:
        """A matplotlib figure of the current policy (for TensorBoard), or None."""


@dataclass(frozen=True)
class SessionSpec:
    """Settings of one learning session."""

    strategy: str
    seed: int
    n_updates: int
    n_rollouts: int
    decay: float
    eliteness: float = 10.0


@dataclass
class SessionResult:
    """A finished session: learning curve (index u = after u updates) and the final policy."""

    spec: SessionSpec
    history: list[dict[str, float]]
    sequence: DMPSequence
    resumed_from: int


def run_session(
    task: LearningTask,
    spec: SessionSpec,
    session_dir: str | os.PathLike,
    *,
    tensorboard_dir: str | os.PathLike | None = None,
    figure_every: int = 10,
    on_update: Callable[[], None] | None = None,
    crash_after: int | None = None,
    max_retries: int = 3,
) -> SessionResult:
    """Run (or resume, or just load) one learning session.

    Args:
        task: the task (policy, costs, evaluation).
        spec: strategy, seed and PI² settings.
        session_dir: where ``checkpoint.pt`` lives.
        tensorboard_dir: event-file folder, or None for no TensorBoard.
        figure_every: log the task's figure every this many updates (0: never).
        on_update: called after every update (e.g. to advance a progress bar).
        crash_after: testing aid: SIGKILL this process after this many updates of the run.
        max_retries: samples to redraw when every roll-out of a sample has a non-finite cost.
    """
    session_dir = Path(session_dir)
    ckpt_path = session_dir / "checkpoint.pt"
    sequence = task.make_sequence()
    opt = PI2(
        task.pi2_groups(sequence),
        n_rollouts=spec.n_rollouts,
        strategy=spec.strategy,  # type: ignore[arg-type]
        decay=spec.decay,
        eliteness=spec.eliteness,
        seed=spec.seed,
    )
    in_batch = bool(getattr(task, "evaluate_in_batch", False))
    history: list[dict[str, float]] = []
    if ckpt_path.exists():
        ckpt = torch_load(ckpt_path)
        if ckpt["spec"] != asdict(spec):
            raise ValueError(
                f"{ckpt_path} belongs to a session with settings {ckpt['spec']}, "
                f"not {asdict(spec)}; use another output directory or delete it"
            )
        sequence.load_state_dict(ckpt["sequence"])
        opt.load_state_dict(ckpt["optimizer"])
        history = ckpt["history"]
    resumed_from = opt.updates
    if resumed_from >= spec.n_updates and len(history) == spec.n_updates + 1:
        return SessionResult(spec, history, sequence, resumed_from)

    monitor = None
    if tensorboard_dir is not None:
        from torchdmp.monitor import TensorBoardMonitor

        monitor = TensorBoardMonitor(tensorboard_dir, purge_step=resumed_from or None)

    def record(metrics: dict[str, float]) -> None:
        # history[u] is the noise-free evaluation of the policy after u updates
        if monitor is not None:
            monitor.log_evaluation(len(history), metrics)
        history.append(metrics)

    try:
        if not in_batch and not history:
            record(task.evaluate(sequence))
        done_here = 0
        while opt.updates < spec.n_updates:
            result = None
            for attempt in range(max_retries):
                with opt.explore(include_mean=in_batch):
                    if in_batch:
                        immediate, terminal, metrics = task.rollout_costs_with_evaluation(sequence)
                    else:
                        immediate, terminal = task.rollout_costs(sequence)
                if in_batch and len(history) == opt.updates:
                    record(metrics)
                try:
                    result = opt.step(immediate, terminal)
                    break
                except NonFiniteError:
                    if attempt == max_retries - 1:
                        raise
            assert result is not None
            u = opt.updates
            if not in_batch:
                record(task.evaluate(sequence))
            if monitor is not None:
                monitor.log_update(u, result, opt)
                if figure_every and (u % figure_every == 0 or u == spec.n_updates):
                    fig = task.figure(sequence, f"{spec.strategy}, seed {spec.seed}, update {u}")
                    if fig is not None:
                        monitor.log_figure("policy", fig, u)
            if in_batch and u == spec.n_updates:
                record(task.evaluate(sequence))
            atomic_torch_save(
                ckpt_path,
                {
                    "spec": asdict(spec),
                    "sequence": sequence.state_dict(),
                    "optimizer": opt.state_dict(),
                    "history": history,
                },
            )
            if on_update is not None:
                on_update()
            done_here += 1
            if crash_after is not None and done_here >= crash_after:
                if monitor is not None:
                    monitor.flush()
                os.kill(os.getpid(), signal.SIGKILL)
        if in_batch and len(history) == spec.n_updates:  # resumed after the last step
            record(task.evaluate(sequence))
        if monitor is not None:
            hparams = {**getattr(task, "hparams", dict)(), **asdict(spec)}
            monitor.log_hparams(hparams, {"final_total": history[-1]["total"]})
    finally:
        if monitor is not None:
            monitor.close()
    return SessionResult(spec, history, sequence, resumed_from)
