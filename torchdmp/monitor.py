"""TensorBoard monitoring of PI² learning.

    monitor = TensorBoardMonitor("runs/my-experiment")
    for update in range(n):
        with opt.explore():
            rollout = policy()
        result = opt.step(costs)
        monitor.log_update(update, result, opt, evaluation={"total": eval_cost})
    monitor.close()

Needs the ``tensorboard`` package (``pip install torchdmp[monitor]``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from torchdmp.pi2 import PI2, PI2Result


class TensorBoardMonitor:
    """Writes per-update PI² statistics to TensorBoard event files.

    Scalars per update: the evaluation metrics given by the caller (``eval/…``), the
    statistics of the K sampled roll-out costs (``rollouts/…``), the exploration standard
    deviation of every parameter group (``exploration/…``), the effective sample size
    1/Σ P² of the weights of each primitive, the number of roll-outs with non-finite cost
    and the number of steps skipped so far for too few finite roll-outs (``pi2/…``).

    Args:
        log_dir: folder of the event files.
        purge_step: TensorBoard hides the events with step ≥ ``purge_step`` written before
            this writer started, so curves do not fork. When resuming from a checkpoint made
            after u updates that already logged step u, pass u + 1.
    """

    def __init__(self, log_dir: str | os.PathLike, purge_step: int | None = None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(log_dir=str(log_dir), purge_step=purge_step)

    def log_update(
        self,
        step: int,
        result: PI2Result,
        optimizer: PI2,
        evaluation: Mapping[str, float] | None = None,
    ) -> None:
        """Log one update: ``result`` of :meth:`PI2.step` and optional evaluation metrics."""
        w = self.writer
        if evaluation:
            self.log_evaluation(step, evaluation)
        costs = result.total_costs[torch.isfinite(result.total_costs)]
        if costs.numel():
            w.add_scalar("rollouts/cost_mean", costs.mean().item(), step)
            w.add_scalar("rollouts/cost_min", costs.min().item(), step)
            w.add_scalar("rollouts/cost_max", costs.max().item(), step)
            w.add_scalar(
                "rollouts/cost_std", costs.std().item() if costs.numel() > 1 else 0.0, step
            )
        for group, sigma in zip(optimizer.param_groups, result.sigma, strict=True):
            tag = f"exploration/sigma_{group['role']}_dmp{group['primitive'] + 1}"
            w.add_scalar(tag, sigma.max().item(), step)
        for d, ess in enumerate(result.effective_sample_size.tolist()):
            w.add_scalar(f"pi2/effective_sample_size_dmp{d + 1}", ess, step)
        w.add_scalar("pi2/n_invalid_rollouts", result.n_invalid, step)
        w.add_scalar("pi2/skipped_steps", optimizer.skipped_steps, step)

    def log_evaluation(self, step: int, metrics: Mapping[str, float]) -> None:
        """Log the noise-free evaluation metrics of the policy after ``step`` updates."""
        for name, value in metrics.items():
            self.writer.add_scalar(f"eval/{name}", float(value), step)

    def log_figure(self, tag: str, figure: Any, step: int) -> None:
        """Log a matplotlib figure (closed afterwards)."""
        self.writer.add_figure(tag, figure, step, close=True)

    def log_hparams(self, hparams: Mapping[str, Any], metrics: Mapping[str, float]) -> None:
        """Log the hyper-parameters with the final metrics (TensorBoard's HPARAMS tab)."""
        clean = {
            k: v if isinstance(v, int | float | str | bool) else str(v) for k, v in hparams.items()
        }
        self.writer.add_hparams(
            clean, {f"hparam/{k}": float(v) for k, v in metrics.items()}, run_name="."
        )

    def flush(self) -> None:
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
