"""Why is hierarchical PI² not the lowest on pick-and-place? An ablation of its goal learning.

Hierarchical PI² differs from shape-only PI² in two ways: it *explores* the goals (noise
ε^g on g₁, g₂ in every roll-out) and it *moves* them (the subgoal update of Eq. 20–23). To
tell which one costs it the lead, this script runs, moving up, with the same seeds:

* ``shape``: shape only (no goal noise, goals fixed);
* ``hierarchical``: the paper's algorithm;
* ``noise-only``: hierarchical, but the goals are put back after every update: the
  roll-outs carry the goal noise, the goals never move (the interference alone);
* ``hierarchical-sigma-goal-0.005``: hierarchical with a quarter of the goal noise;
* ``hierarchical-z``: hierarchical with the goals explored in z only (the heights F1, F2).

Each session is 12 updates of K = 5 (60 roll-outs) from the imitated demonstration, as in
the reproduction. Prints, per variant, the final noise-free cost (mean ± sample std over
the seeds), the cost after 15 and 30 roll-outs, and F1; writes ``--out`` as JSON.

Usage: ``python scripts/ablate_pick_and_place.py [--seeds 0 1 2 3 4] [--jobs 2]``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

VARIANTS = {
    "shape": {"strategy": "shape"},
    "hierarchical": {"strategy": "hierarchical"},
    "noise-only": {"strategy": "hierarchical", "freeze_goals": True},
    "hierarchical-sigma-goal-0.005": {"strategy": "hierarchical", "sigma_goal": 0.005},
    "hierarchical-z": {"strategy": "hierarchical", "goal_axes": "z"},
}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--direction", choices=("up", "down"), default="up")
    p.add_argument("--jobs", type=int, default=2, help="sessions in parallel")
    p.add_argument("--out", type=Path, default=Path("runs/ablation_pick_and_place.json"))
    args = p.parse_args(argv)
    if args.jobs < 1:
        p.error(f"--jobs must be >= 1, got {args.jobs}")
    return args


def session(job: tuple[str, int, str]) -> dict:
    """One learning session of a variant; the learning curve and F1 after every update."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    from torchdmp import PI2
    from torchdmp.tasks.pick_and_place import PickAndPlaceConfig, PickAndPlaceTask

    torch.set_num_threads(1)
    name, seed, direction = job
    spec = dict(VARIANTS[name])
    freeze = spec.pop("freeze_goals", False)
    config = PickAndPlaceConfig(direction=direction, seed=seed, **spec)
    task = PickAndPlaceTask(config)
    seq = task.make_sequence()
    opt = PI2(
        task.pi2_groups(seq),
        n_rollouts=config.n_rollouts,
        strategy=config.strategy,  # type: ignore[arg-type]
        decay=config.decay,
        eliteness=config.eliteness,
        seed=seed,
    )
    goals = [p.goal.detach().clone() for p in seq.primitives]
    curve, f1 = [], []
    for _ in range(config.n_updates):
        with opt.explore(include_mean=True):
            immediate, terminal, metrics = task.rollout_costs_with_evaluation(seq)
        curve.append(metrics["total"])
        f1.append(metrics["F1"])
        opt.step(immediate, terminal)
        if freeze:
            with torch.no_grad():
                for p, g in zip(seq.primitives, goals, strict=True):
                    p.goal.copy_(g)
    final = task.evaluate(seq)
    curve.append(final["total"])
    f1.append(final["F1"])
    return {"variant": name, "seed": seed, "curve": curve, "F1": f1, "final": final}


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import numpy as np

    jobs = [(v, s, args.direction) for v in args.variants for s in args.seeds]
    t0 = time.perf_counter()
    results: list[dict] = []
    if args.jobs == 1:
        for job in jobs:
            results.append(session(job))
            print(f"  {job[0]} seed {job[1]} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    else:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(args.jobs) as pool:
            for r in pool.imap_unordered(session, jobs):
                results.append(r)
                print(
                    f"  {r['variant']} seed {r['seed']} done ({time.perf_counter() - t0:.0f} s)",
                    flush=True,
                )
    k = 5
    summary = {}
    print(f"\n{'variant':32}{'final (mean ± std)':>22}{'@15':>8}{'@30':>8}{'F1 (m)':>10}")
    for v in args.variants:
        runs = sorted((r for r in results if r["variant"] == v), key=lambda r: r["seed"])
        curves = np.array([r["curve"] for r in runs])
        f1 = np.array([r["F1"][-1] for r in runs])
        std = float(curves[:, -1].std(ddof=1)) if len(runs) > 1 else float("nan")
        summary[v] = {
            "final_mean": float(curves[:, -1].mean()),
            "final_std": std,
            "after_15_rollouts": float(curves[:, 15 // k].mean()),
            "after_30_rollouts": float(curves[:, 30 // k].mean()),
            "F1_mean": float(f1.mean()),
            "curves": curves.tolist(),
            "seeds": [r["seed"] for r in runs],
        }
        s = summary[v]
        print(
            f"{v:32}{s['final_mean']:>14.3f} ± {std:<6.3f}{s['after_15_rollouts']:>8.3f}"
            f"{s['after_30_rollouts']:>8.3f}{s['F1_mean']:>10.3f}"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"direction": args.direction, "variants": summary}, indent=2))
    print(f"\n{len(jobs)} sessions in {time.perf_counter() - t0:.0f} s; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
