"""Fit the via-point task's start, subgoal and end to the paper's five published totals.

The paper gives the via-points, their times and the five total costs (initial 191, shape 49,
goal 66, greedy 43, hierarchical 40) but not the start x₀, the initial subgoal g₁ or the end
g₂. This script searches the six unknown coordinates (x, y of each point; z stays 0.3 and is
ignored by the cost) by Nelder–Mead on

    objective = Σ_c ((ours_c − paper_c) / paper_c)²,   c ∈ {initial, shape, goal, greedy,
                                                             hierarchical},

where ``ours_c`` is the mean final cost over ``--seeds`` learning sessions run in memory
(same settings as the reproduction: K = 8, 40 updates, γ = 0.95, …; fixed seeds, so the
objective is deterministic). With ``--random N`` a global stage comes first: N points drawn
uniformly in [0.3, 1.1]² for each of the three points are scored on the two totals that
depend most on the geometry (initial and goal-only), the best ``--candidates`` of them are
scored on all five, and Nelder–Mead starts from the best of those (else from the
defaults). It prints the best points, the objective and the five numbers,
and writes them to ``--out`` as JSON. Then check mechanisms A–D with
``torchdmp-viapoint --start … --subgoal … --end …`` (5 seeds) before adopting the fit.

Usage: ``python scripts/fit_viapoint_points.py [--seeds 0 1 2] [--evaluations 120]``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

PAPER = {"initial": 191.0, "shape": 49.0, "goal": 66.0, "greedy": 43.0, "hierarchical": 40.0}
STRATEGIES = ("shape", "goal", "greedy", "hierarchical")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="sessions per cost")
    p.add_argument("--evaluations", type=int, default=120, help="objective evaluations at most")
    p.add_argument("--out", type=Path, default=Path("runs/viapoint_fit.json"), help="result file")
    p.add_argument("--random", type=int, default=0, help="points of the global stage (0: none)")
    p.add_argument("--candidates", type=int, default=8, help="global-stage points scored fully")
    p.add_argument("--seed", type=int, default=0, help="seed of the global stage's draws")
    args = p.parse_args(argv)
    if args.evaluations < 1:
        p.error(f"--evaluations must be >= 1, got {args.evaluations}")
    return args


def session_cost(config, seed: int) -> float:
    """Final noise-free total after ``config.n_updates`` PI² updates, in memory."""
    from torchdmp import PI2
    from torchdmp.tasks.viapoint import ViapointTask

    task = ViapointTask(config.replace(seed=seed))
    seq = task.make_sequence()
    opt = PI2(
        task.pi2_groups(seq),
        n_rollouts=config.n_rollouts,
        strategy=config.strategy,
        decay=config.decay,
        eliteness=config.eliteness,
        seed=seed,
    )
    for _ in range(config.n_updates):
        with opt.explore():
            immediate, _ = task.rollout_costs(seq)
        opt.step(immediate)
    return task.evaluate(seq)["total"]


def totals(points, seeds, strategies=STRATEGIES) -> dict[str, float]:
    """The totals (initial and ``strategies``) for start/subgoal/end (x, y) = ``points``."""
    import numpy as np

    from torchdmp.tasks.viapoint import ViapointConfig, initial_cost

    z = 0.3
    start, sub, end = ((float(points[i]), float(points[i + 1]), z) for i in (0, 2, 4))
    base = ViapointConfig(start=start, subgoal=sub, end=end)
    out = {"initial": initial_cost(base)}
    for strategy in strategies:
        cfg = base.replace(strategy=strategy)
        out[strategy] = float(np.mean([session_cost(cfg, s) for s in seeds]))
    return out


def objective(t: dict[str, float]) -> float:
    return sum(((t[c] - PAPER[c]) / PAPER[c]) ** 2 for c in PAPER)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import numpy as np
    import torch
    from scipy.optimize import minimize

    from torchdmp.tasks.viapoint import ViapointConfig

    torch.set_num_threads(1)
    d = ViapointConfig()
    x0 = np.array([*d.start[:2], *d.subgoal[:2], *d.end[:2]])
    log: list[dict] = []
    t0 = time.perf_counter()

    def f(x: np.ndarray) -> float:
        t = totals(x, args.seeds)
        value = objective(t)
        log.append({"points": x.tolist(), "totals": t, "objective": value})
        best = min(e["objective"] for e in log)
        print(
            f"[{len(log):3d}] {time.perf_counter() - t0:6.0f} s  objective {value:.4f} "
            f"(best {best:.4f})  " + " ".join(f"{c} {t[c]:.1f}" for c in PAPER),
            flush=True,
        )
        return value

    stage: list[dict] = []
    if args.random > 0:
        rng = np.random.default_rng(args.seed)
        for n in range(args.random):
            x = rng.uniform(0.3, 1.1, size=6)
            t = totals(x, args.seeds, strategies=("goal",))
            score = sum(((t[c] - PAPER[c]) / PAPER[c]) ** 2 for c in ("initial", "goal"))
            stage.append({"points": x.tolist(), "totals": t, "score": score})
            if (n + 1) % 20 == 0:
                best = min(stage, key=lambda e: e["score"])
                t = best["totals"]
                print(
                    f"global [{n + 1}/{args.random}] best initial+goal score {best['score']:.4f}"
                    f" (initial {t['initial']:.1f}, goal {t['goal']:.1f})",
                    flush=True,
                )
        for e in sorted(stage, key=lambda e: e["score"])[: args.candidates]:
            f(np.array(e["points"]))
        x0 = np.array(min(log, key=lambda e: e["objective"])["points"])
    res = minimize(
        f,
        x0,
        method="Nelder-Mead",
        options={"maxfev": args.evaluations, "initial_simplex": None, "xatol": 5e-3, "fatol": 1e-3},
    )
    best = min(log, key=lambda e: e["objective"])
    report = {
        "method": "Nelder-Mead over the x, y of start, subgoal and end (z = 0.3)",
        "objective": "sum over the five totals of ((ours - paper) / paper)^2",
        "seeds": args.seeds,
        "evaluations": len(log),
        "global_stage": {"points": args.random, "candidates": args.candidates, "seed": args.seed},
        "defaults": {"points": [*d.start[:2], *d.subgoal[:2], *d.end[:2]]},
        "first_evaluation": log[0],
        "best": best,
        "paper": PAPER,
        "converged": bool(res.success),
        "seconds": time.perf_counter() - t0,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    p = best["points"]
    print(
        f"\nbest objective {best['objective']:.4f} after {len(log)} evaluations: "
        f"--start {p[0]:.3f},{p[1]:.3f},0.3 --subgoal {p[2]:.3f},{p[3]:.3f},0.3 "
        f"--end {p[4]:.3f},{p[5]:.3f},0.3"
    )
    print("  " + "  ".join(f"{c}: {best['totals'][c]:.1f} (paper {PAPER[c]:.0f})" for c in PAPER))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
