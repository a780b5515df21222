"""A contextual pipeline on the via-point task: a network maps the via-points to a policy,
trained by gradient descent through the differentiable roll-out, then PI² fine-tunes it.

1. **Context**: the two via-points (x₁, y₁, x₂, y₂) of the via-point task, each coordinate
   drawn uniformly within ±``--half-width`` (default 0.1 m) of the paper's (0.65, 0.75) and
   (0.55, 0.85); everything else is the task's default configuration.
2. **Network** (:class:`PolicyNet`): an MLP from the normalised context to the 63 parameters
   the task's PI² learns (θ₁, g₁, θ₂, see :class:`torchdmp.layout.ParameterLayout`), in the
   task's scale: parameters = initial policy + σ ⊙ output, σ the task's exploration standard
   deviation per entry (1 for θ, 0.02 m for g₁). The last layer starts at zero, so the
   untrained network outputs the task's default initial policy.
3. **Training**: Adam on the mean cost of random context batches, the cost of Eq. 17
   computed differentiably (:func:`differentiable_cost`, tested equal to the task's own
   :func:`torchdmp.tasks.viapoint.evaluate`) through the batched DMP roll-out, which is
   differentiable in θ and g.
4. **Fine-tuning**: for each of ``--contexts`` unseen contexts (their own seed), hierarchical
   PI² starts from the network's output, on the task's cost, with the task's settings
   (K = 8, γ = 0.95, h = 10, R = 10⁻⁶ I) but a tenth of its exploration (Σθ = 0.1·γ^u,
   Σg = 0.002·γ^u, ``--finetune-sigma``): the network's policy is already better than what
   PI² reaches from the straight lines (~44), and exploring with the task's Σθ = 1 moves it
   back up to that level (measured: 30.2 → 46.2 with 300 training steps, 5 contexts).

Reported over the unseen contexts, mean ± sample std (ddof = 1): the task's cost (its own
``evaluate``) of the default initial policy, of the network's output, and after fine-tuning.

    python scripts/contextual_viapoint.py                       # ~1 min on 2 cores
    python scripts/contextual_viapoint.py --train-steps 200 --contexts 5 --updates 10
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn

from torchdmp import PI2, DMPSequence
from torchdmp.layout import ParameterLayout
from torchdmp.pi2_updates import control_cost
from torchdmp.tasks.viapoint import (
    ViapointConfig,
    evaluate,
    make_sequence,
    pi2_groups,
    viapoint_costs,
)

#: the paper's via-points, the centre of the context range, (2, 2)
PAPER_VIAPOINTS = ((0.65, 0.75), (0.55, 0.85))
F64 = torch.float64


def sample_contexts(n: int, half_width: float, generator: torch.Generator) -> torch.Tensor:
    """(n, 2, 2) via-points, each coordinate uniform within ±half_width of the paper's."""
    centre = torch.tensor(PAPER_VIAPOINTS, dtype=F64)
    offsets = (2 * torch.rand(n, 2, 2, generator=generator, dtype=F64) - 1) * half_width
    return centre + offsets


def task_layout(config: ViapointConfig) -> tuple[DMPSequence, ParameterLayout]:
    """The task's initial sequence and the layout of what its PI² learns (θ₁, g₁, θ₂)."""
    sequence = make_sequence(config)
    return sequence, ParameterLayout(sequence, pi2_groups(sequence, config))


class PolicyNet(nn.Module):
    """Context (B, 2, 2) → the task's learned parameters (B, n), in the task's scale.

    parameters = initial + scale ⊙ MLP((context − paper's via-points) / half_width); the
    MLP's last layer is zero at the start (the output is then the initial policy).
    """

    def __init__(self, layout: ParameterLayout, half_width: float, hidden: int = 64) -> None:
        super().__init__()
        self.half_width = half_width
        self.mlp = nn.Sequential(
            nn.Linear(4, hidden, dtype=F64),
            nn.Tanh(),
            nn.Linear(hidden, hidden, dtype=F64),
            nn.Tanh(),
            nn.Linear(hidden, layout.size, dtype=F64),
        )
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)
        self.register_buffer("centre", torch.tensor(PAPER_VIAPOINTS, dtype=F64))
        self.register_buffer("initial", layout.initial.clone())
        self.register_buffer("scale", layout.scale.clone())

    def forward(self, contexts: torch.Tensor) -> torch.Tensor:
        x = ((contexts - self.centre) / self.half_width).reshape(-1, 4)  # (B, 4)
        return self.initial + self.scale * self.mlp(x)  # (B, n)


def differentiable_cost(
    sequence: DMPSequence,
    layout: ParameterLayout,
    flat: torch.Tensor,
    contexts: torch.Tensor,
    config: ViapointConfig,
) -> dict[str, torch.Tensor]:
    """Eq. 17 for a batch of parameters and contexts, differentiable in the parameters.

    The task's :func:`~torchdmp.tasks.viapoint.viapoint_costs` takes one set of via-points
    (the configuration's); this is the same cost with one pair of via-points per member:
    10³ |x_xy(t_d) − v_d| at the via-point's sample, |ẋ|² summed over every sample, and the
    control cost of :func:`~torchdmp.pi2_updates.control_cost` for the noise-free θ.

    Args:
        sequence, layout: from :func:`task_layout` (the sequence's own values are not used
            for the entries in the layout).
        flat: (B, n) parameters.
        contexts: (B, 2, 2) via-points.
        config: the task's settings (weights, via-point times, R).

    Returns:
        ``viapoint``, ``velocity``, ``control``: (B, 2) per primitive; ``total``: (B,).
    """
    params = layout.tensors(flat)
    rollout = torch.func.functional_call(sequence, params, ())
    via, vel, ctrl = [], [], []
    for d, (prim, out) in enumerate(zip(sequence.primitives, rollout.primitives, strict=True)):
        i = round(config.via_times[d] / config.dt)
        x = out.positions[:, i, :2]  # (B, 2)
        via.append(config.viapoint_weight * (x - contexts[:, d]).norm(dim=-1))
        vel.append(config.velocity_weight * (out.velocities**2).sum((-1, -2)))
        name = f"primitives.{d}.theta"
        theta = params.get(name, prim.theta.detach().expand(flat.shape[0], *prim.theta.shape))
        zero = torch.zeros(1, *theta.shape[1:], dtype=theta.dtype)
        act = out.activations
        per_member = torch.func.vmap(
            lambda th, act=act, z=zero: control_cost(th, z, act, config.control_cost)[0].sum()
        )
        ctrl.append(per_member(theta))
    costs = {
        "viapoint": torch.stack(via, -1),
        "velocity": torch.stack(vel, -1),
        "control": torch.stack(ctrl, -1),
    }
    costs["total"] = sum(costs.values()).sum(-1)
    return costs


def task_cost(context: torch.Tensor, flat: torch.Tensor, config: ViapointConfig) -> float:
    """The task's own total cost (:func:`~torchdmp.tasks.viapoint.evaluate`) of the
    parameters ``flat`` (n,) for the via-points ``context`` (2, 2)."""
    cfg = config.replace(viapoints=tuple(map(tuple, context.tolist())))
    sequence, layout = task_layout(cfg)
    layout.write(flat.detach())
    _, costs = evaluate(sequence, cfg)
    return float(costs.totals()["total"])


def train(
    net: PolicyNet,
    sequence: DMPSequence,
    layout: ParameterLayout,
    config: ViapointConfig,
    steps: int,
    batch: int,
    lr: float,
    half_width: float,
    generator: torch.Generator,
) -> list[float]:
    """Adam on the mean differentiable cost of fresh random contexts; the loss per step."""
    optimizer = torch.optim.Adam(net.parameters(), lr=lr)
    losses = []
    for _ in range(steps):
        contexts = sample_contexts(batch, half_width, generator)
        loss = differentiable_cost(sequence, layout, net(contexts), contexts, config)["total"]
        loss = loss.mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    return losses


def finetune(
    context: torch.Tensor,
    flat: torch.Tensor,
    config: ViapointConfig,
    updates: int,
    seed: int,
    sigma_factor: float = 1.0,
) -> tuple[torch.Tensor, list[float]]:
    """Hierarchical PI² from the parameters ``flat`` (n,) for the via-points ``context``
    (2, 2), with the task's PI² settings and cost, its exploration σ (Σθ and Σg) scaled by
    ``sigma_factor``.

    Returns:
        The fine-tuned parameters (n,) and the noise-free task cost after 0 … ``updates``
        updates.
    """
    cfg = config.replace(
        viapoints=tuple(map(tuple, context.tolist())),
        strategy="hierarchical",
        sigma_shape=config.sigma_shape * sigma_factor,
        sigma_goal=config.sigma_goal * sigma_factor,
    )
    sequence, layout = task_layout(cfg)
    layout.write(flat.detach())
    optimizer = PI2(
        pi2_groups(sequence, cfg),
        n_rollouts=cfg.n_rollouts,
        strategy="hierarchical",
        decay=cfg.decay,
        eliteness=cfg.eliteness,
        seed=seed,
    )
    curve = [float(evaluate(sequence, cfg)[1].totals()["total"])]
    for _ in range(updates):
        with torch.no_grad(), optimizer.explore():
            rollout = sequence()  # K noisy roll-outs
        optimizer.step(viapoint_costs(rollout, cfg).immediate)
        curve.append(float(evaluate(sequence, cfg)[1].totals()["total"]))
    return layout.flatten(), curve


def mean_std(values: list[float]) -> dict[str, float]:
    """Mean and sample standard deviation (ddof = 1)."""
    return {"mean": statistics.fmean(values), "std": statistics.stdev(values)}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--half-width", type=float, default=0.1, help="context range (m)")
    parser.add_argument("--hidden", type=int, default=64, help="units per hidden layer")
    parser.add_argument("--train-steps", type=int, default=1500, help="Adam steps")
    parser.add_argument("--batch", type=int, default=64, help="contexts per Adam step")
    parser.add_argument("--lr", type=float, default=3e-3, help="Adam's learning rate")
    parser.add_argument("--contexts", type=int, default=20, help="unseen test contexts (>= 2)")
    parser.add_argument("--updates", type=int, default=40, help="PI² updates per context")
    parser.add_argument(
        "--finetune-sigma",
        type=float,
        default=0.1,
        help="PI²'s exploration σ in fine-tuning, as a multiple of the task's (with the "
        "task's own σ, PI² moves the network's policy back up to its own level, ~45)",
    )
    parser.add_argument("--seed", type=int, default=0, help="training seed")
    parser.add_argument(
        "--test-seed", type=int, default=1000, help="seed of the test contexts (PI²: +i)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", type=Path, default=Path("runs/contextual_viapoint/results.json"))
    args = parser.parse_args(argv)
    if not (0 < args.half_width < 0.3):
        parser.error(f"--half-width must be in (0, 0.3) m, got {args.half_width}")
    for name in ("hidden", "batch", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    for name in ("train_steps", "updates", "seed", "test_seed"):
        if getattr(args, name) < 0:
            parser.error(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    if not (args.finetune_sigma > 0 and args.finetune_sigma < float("inf")):
        parser.error(f"--finetune-sigma must be a finite number > 0, got {args.finetune_sigma}")
    if args.contexts < 2:
        parser.error(f"--contexts must be >= 2 (for a sample std), got {args.contexts}")
    if not (args.lr > 0 and args.lr < float("inf")):
        parser.error(f"--lr must be a finite number > 0, got {args.lr}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    config = ViapointConfig()
    sequence, layout = task_layout(config)
    torch.manual_seed(args.seed)  # the network's initial weights
    net = PolicyNet(layout, args.half_width, args.hidden)
    generator = torch.Generator().manual_seed(args.seed)
    losses = train(
        net,
        sequence,
        layout,
        config,
        args.train_steps,
        args.batch,
        args.lr,
        args.half_width,
        generator,
    )
    train_s = time.perf_counter() - start
    print(
        f"trained {args.train_steps} Adam steps in {train_s:.1f} s: "
        f"batch cost {losses[0] if losses else float('nan'):.1f} → "
        f"{statistics.fmean(losses[-50:]) if losses else float('nan'):.1f}"
    )

    tests = sample_contexts(
        args.contexts, args.half_width, torch.Generator().manual_seed(args.test_seed)
    )
    with torch.no_grad():
        predicted = net(tests)  # (C, n)
    rows = []
    for i, context in enumerate(tests):
        tuned, curve = finetune(
            context, predicted[i], config, args.updates, args.test_seed + i, args.finetune_sigma
        )
        rows.append(
            {
                "viapoints": context.tolist(),
                "initial": task_cost(context, layout.initial, config),
                "network": task_cost(context, predicted[i], config),
                "finetuned": task_cost(context, tuned, config),
                "finetune_curve": curve,
            }
        )
    wall = time.perf_counter() - start
    table = {
        name: mean_std([r[name] for r in rows]) for name in ("initial", "network", "finetuned")
    }
    labels = {
        "initial": "default initial policy",
        "network": "network alone",
        "finetuned": f"network + {args.updates} PI² updates (hierarchical)",
    }
    print(
        f"\ntask cost over {args.contexts} unseen contexts (seed {args.test_seed}), "
        "mean ± sample std (ddof = 1)"
    )
    print(f"| {'policy':<44} | {'cost':>16} |")
    print(f"|{'-' * 46}|{'-' * 17}:|")
    for name, label in labels.items():
        cell = f"{table[name]['mean']:.1f} ± {table[name]['std']:.1f}"
        print(f"| {label:<44} | {cell:>16} |")
    print(f"wall time {wall:.1f} s (training {train_s:.1f} s)")
    result = {
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "table": table,
        "n_contexts": args.contexts,
        "train_losses": losses,
        "train_s": train_s,
        "wall_s": wall,
        "contexts": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
