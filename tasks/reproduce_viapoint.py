"""Reproduce the via-point experiment of Stulp & Schaal (2011), section IV (Figs. 6–8).

Runs the four learning strategies (shape, goal, greedy, hierarchical) for several learning
sessions each and writes, under ``--out`` (default ``runs/viapoint``):

* ``results.json``: per strategy the final cost of the noise-free roll-out (mean, std over
  sessions), its components per DMP, the learning curves, the learned subgoal g₁, and the
  paper's numbers beside ours with the checks of Fig. 8's mechanisms A–D;
* ``paths.png`` (Figs. 6–7), ``costs.png`` (Fig. 8), ``learning_curves.png``;
* ``tensorboard/<strategy>/seed<k>/``: TensorBoard event files
  (``tensorboard --logdir runs/viapoint/tensorboard``);
* ``sessions/<strategy>_seed<k>/checkpoint.pt``: the state after every update. A killed run
  started again with the same command resumes from the last completed update.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from torchdmp import end_errors
from torchdmp.checkpoint import atomic_write_json
from torchdmp.tasks import figures
from torchdmp.tasks.runner import SessionResult, SessionSpec, run_session
from torchdmp.tasks.viapoint import (
    ViapointConfig,
    ViapointTask,
    draw_paths,
    evaluate,
    make_sequence,
)

STRATEGY_ORDER = ("shape", "goal", "greedy", "hierarchical")
#: The paper's total costs (section IV, Figs. 6–8).
PAPER = {"initial": 191.0, "shape": 49.0, "goal": 66.0, "greedy": 43.0, "hierarchical": 40.0}
#: v0.1 (primitives ending away from their goals: Eq. 2 literally, no settling phase), 5 seeds,
#: sample std; rerun with ``--forcing-end decay --settling-time 0``.
BEFORE = {
    "initial": 192.6,
    "shape": (50.8, 3.4),
    "goal": (108.6, 0.3),
    "greedy": (46.7, 11.3),
    "hierarchical": (39.5, 2.45),
}
COMPONENT_COLOURS = {"viapoint": "tab:blue", "velocity": "tab:green", "control": "tab:gray"}


def _pair(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None


def build_parser() -> argparse.ArgumentParser:
    d = ViapointConfig()
    p = argparse.ArgumentParser(
        prog="torchdmp-viapoint",
        description="Reproduce the via-point experiment (Stulp & Schaal 2011, section IV).",
    )
    p.add_argument("--out", type=Path, default=Path("runs/viapoint"), help="output directory")
    p.add_argument(
        "--strategies",
        nargs="+",
        default=list(STRATEGY_ORDER),
        help="learning strategies to run (shape goal greedy hierarchical)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=[0, 1, 2, 3, 4],
        help="one learning session per seed",
    )
    p.add_argument("--updates", type=int, default=d.n_updates, help="PI² updates per session")
    p.add_argument("--rollouts", type=int, default=d.n_rollouts, help="K, roll-outs per update")
    p.add_argument("--sigma-shape", type=float, default=d.sigma_shape, help="Σθ at u = 0 (std)")
    p.add_argument("--sigma-goal", type=float, default=d.sigma_goal, help="Σg at u = 0 (std)")
    p.add_argument("--decay", type=float, default=d.decay, help="γ, σ_u = σ γ^u")
    p.add_argument("--eliteness", type=float, default=d.eliteness, help="h of PI²'s weights")
    p.add_argument("--viapoints", type=_pair, nargs=2, default=d.viapoints, metavar="X,Y")
    p.add_argument("--via-times", type=float, nargs=2, default=d.via_times, metavar="T")
    p.add_argument("--start", type=_pair, default=d.start, metavar="X,Y,Z")
    p.add_argument("--subgoal", type=_pair, default=d.subgoal, metavar="X,Y,Z")
    p.add_argument("--end", type=_pair, default=d.end, metavar="X,Y,Z")
    p.add_argument(
        "--learn-end",
        action="store_true",
        help="also learn the final goal g2 (the paper learns only the subgoal g1)",
    )
    p.add_argument(
        "--forcing-end",
        choices=("vanish", "decay"),
        default=d.forcing_end,
        help="'vanish': the forcing term is gated to zero at the end of each DMP's movement; "
        "'decay': Eq. 2 literally (v0.1)",
    )
    p.add_argument(
        "--settling-time",
        type=float,
        default=d.settling_time,
        help="seconds of settling appended to each DMP (default: tau/2)",
    )
    p.add_argument(
        "--figure-every",
        type=int,
        default=10,
        help="log the path figure to TensorBoard every N updates (0: never)",
    )
    p.add_argument("--no-tensorboard", action="store_true", help="write no event files")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--crash-after", type=int, default=None, help=argparse.SUPPRESS)
    return p


def config_from_args(args: argparse.Namespace) -> ViapointConfig:
    return ViapointConfig(
        viapoints=tuple(tuple(v) for v in args.viapoints),
        via_times=tuple(args.via_times),
        start=tuple(args.start),
        subgoal=tuple(args.subgoal),
        end=tuple(args.end),
        n_rollouts=args.rollouts,
        n_updates=args.updates,
        sigma_shape=args.sigma_shape,
        sigma_goal=args.sigma_goal,
        decay=args.decay,
        eliteness=args.eliteness,
        learn_end=args.learn_end,
        forcing_end=args.forcing_end,
        settling_time=args.settling_time,
    )


def summarise(config: ViapointConfig, sessions: dict[str, list[SessionResult]]) -> dict:
    """results.json content: our numbers, the paper's, and the Fig. 8 mechanism checks."""
    _, initial_costs = evaluate(make_sequence(config), config)
    init = initial_costs.totals()
    initial = {
        "total": float(init["total"]),
        "components": {k: init[k].tolist() for k in ("viapoint", "velocity", "control")},
    }
    out: dict = {"config": config.to_dict(), "initial": initial, "strategies": {}}
    for strategy, runs in sessions.items():
        final = [r.history[-1] for r in runs]
        totals = np.array([f["total"] for f in final])
        comps = {
            name: [float(np.mean([f[f"{name}_dmp{d}"] for f in final])) for d in (1, 2)]
            for name in ("viapoint", "velocity", "control")
        }
        out["strategies"][strategy] = {
            "seeds": [r.spec.seed for r in runs],
            "final_total": {"mean": float(totals.mean()), "std": sample_std(totals)},
            "final_totals": totals.tolist(),
            "components": comps,
            "subgoal": [[f[f"subgoal_{a}"] for a in "xyz"] for f in final],
            "learning_curves": [[h["total"] for h in r.history] for r in runs],
            "boundary": boundary_figures([r.sequence for r in runs]),
        }
    out["boundary"] = {
        key: max(s["boundary"][key] for s in out["strategies"].values())
        for key in ("max_end_gap_m", "max_end_speed_m_s")
    }
    out["paper"] = PAPER
    out["before"] = BEFORE
    out["comparison"] = compare(out)
    return out


def sample_std(values) -> float:
    """Sample standard deviation (ddof = 1); NaN for fewer than two values."""
    values = np.asarray(values, dtype=float)
    return float(values.std(ddof=1)) if values.size > 1 else float("nan")


def boundary_figures(sequences) -> dict:
    """Largest end gap |x_d(T) − g_d| and end speed |ẋ_d(T)| over the primitives of the
    learned (noise-free) policies: the jumps a concatenated path would make."""
    gaps, speeds = [], []
    for seq in sequences:
        with torch.no_grad():
            gap, speed = end_errors(seq, seq())
        gaps.append(float(gap.max()))
        speeds.append(float(speed.max()))
    return {"max_end_gap_m": max(gaps), "max_end_speed_m_s": max(speeds)}


def compare(results: dict) -> dict:
    """Paper vs ours, and the mechanisms 'A'–'D' of Fig. 8 as booleans with their figures."""
    s = results["strategies"]
    rows = {"initial": {"paper": PAPER["initial"], "ours": results["initial"]["total"]}}
    for name in STRATEGY_ORDER:
        if name in s:
            rows[name] = {
                "paper": PAPER[name],
                "ours": s[name]["final_total"]["mean"],
                "ours_std": s[name]["final_total"]["std"],
            }
    checks: dict = {}
    means = {k: v["ours"] for k, v in rows.items()}
    if all(k in s for k in STRATEGY_ORDER):
        order = sorted(means, key=means.get)
        checks["order_of_means"] = order
        checks["expected_order"] = ["hierarchical", "greedy", "shape", "goal", "initial"]
        checks["order_as_paper"] = order == checks["expected_order"]
        init_vel = sum(results["initial"]["components"]["velocity"])
        shape_vel = sum(s["shape"]["components"]["velocity"])
        checks["A_shape_raises_velocity_cost"] = {
            "holds": shape_vel > init_vel,
            "initial_velocity": init_vel,
            "shape_velocity": shape_vel,
        }
        goal_via = sum(s["goal"]["components"]["viapoint"])
        shape_via = sum(s["shape"]["components"]["viapoint"])
        checks["B_goal_leaves_viapoint_error"] = {
            "holds": goal_via > 2 * shape_via and goal_via > 5.0,
            "goal_viapoint": goal_via,
            "shape_viapoint": shape_via,
        }
        gv = s["greedy"]["components"]["velocity"]
        hv = s["hierarchical"]["components"]["velocity"]
        checks["C_greedy_dmp1_cheap_at_dmp2_expense"] = {
            "holds": gv[0] < gv[1] and (gv[1] - gv[0]) > abs(hv[1] - hv[0]),
            "greedy_velocity": gv,
            "hierarchical_velocity": hv,
        }

        def split(name: str) -> list[float]:
            c = s[name]["components"]
            return [sum(c[k][d] for k in c) for d in (0, 1)]

        imbalance = {
            n: abs(split(n)[0] - split(n)[1]) / sum(split(n)) for n in ("greedy", "hierarchical")
        }
        checks["D_hierarchical_even_and_lowest"] = {
            "holds": imbalance["hierarchical"] < imbalance["greedy"]
            and means["hierarchical"] == min(means.values()),
            "imbalance": imbalance,
            "hierarchical_per_dmp": split("hierarchical"),
        }
    return {"totals": rows, "checks": checks}


def write_figures(
    out_dir: Path, config: ViapointConfig, sessions: dict[str, list[SessionResult]], results: dict
) -> None:
    initial = make_sequence(config)().positions.detach()
    fig, axes = figures.plt.subplots(
        1, len(sessions), figsize=(4.2 * len(sessions), 4.4), squeeze=False
    )
    for ax, (name, runs) in zip(axes[0], sessions.items(), strict=True):
        best = runs[0]
        learned = best.sequence().positions.detach()
        total = best.history[-1]["total"]
        draw_paths(
            ax,
            config,
            initial,
            learned,
            f"{name} (seed {best.spec.seed}): {results['initial']['total']:.0f} → {total:.0f}",
        )
    fig.tight_layout()
    figures.save(fig, out_dir / "paths.png")
    bars = {"initial": results["initial"]["components"]}
    bars.update({n: results["strategies"][n]["components"] for n in sessions})
    figures.save(
        figures.stacked_bars(
            bars, component_colours=COMPONENT_COLOURS, title="cost components per DMP (cf. Fig. 8)"
        ),
        out_dir / "costs.png",
    )
    curves = {n: np.array(results["strategies"][n]["learning_curves"]) for n in sessions}
    figures.save(
        figures.learning_curves(curves, log=True, title="via-point task, mean ± std"),
        out_dir / "learning_curves.png",
    )


def print_table(results: dict) -> None:
    rows = results["comparison"]["totals"]
    print(f"\n{'':14}{'paper':>8}{'ours (mean ± std)':>22}")
    for name, r in rows.items():
        std = f" ± {r['ours_std']:.1f}" if "ours_std" in r else ""
        print(f"{name:14}{r['paper']:>8.0f}{r['ours']:>14.1f}{std:<8}")
    for name, check in results["comparison"]["checks"].items():
        if isinstance(check, dict):
            print(f"  {name}: {'holds' if check['holds'] else 'does NOT hold'}")
    if "order_of_means" in results["comparison"]["checks"]:
        print("  order of means: " + " < ".join(results["comparison"]["checks"]["order_of_means"]))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        config = config_from_args(args)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    unknown = [s for s in args.strategies if s not in STRATEGY_ORDER]
    if unknown:
        print(
            f"error: unknown strategy {unknown[0]!r}; choose from {list(STRATEGY_ORDER)}",
            file=sys.stderr,
        )
        return 2
    torch.set_num_threads(1)  # tiny tensors: threading costs more than it gains
    out_dir: Path = args.out
    out_dir.mkdir(parents=True, exist_ok=True)
    total_updates = len(args.strategies) * len(args.seeds) * config.n_updates
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=total_updates, desc="via-point", unit="update")
    start = time.perf_counter()
    sessions: dict[str, list[SessionResult]] = {}
    for strategy in args.strategies:
        task = ViapointTask(config.replace(strategy=strategy))
        for seed in args.seeds:
            spec = SessionSpec(
                strategy=strategy,
                seed=seed,
                n_updates=config.n_updates,
                n_rollouts=config.n_rollouts,
                decay=config.decay,
                eliteness=config.eliteness,
            )
            result = run_session(
                task,
                spec,
                out_dir / "sessions" / f"{strategy}_seed{seed}",
                tensorboard_dir=None
                if args.no_tensorboard
                else out_dir / "tensorboard" / strategy / f"seed{seed}",
                figure_every=args.figure_every,
                on_update=None if bar is None else lambda: bar.update(1),
                crash_after=args.crash_after,
            )
            if bar is not None and result.resumed_from:
                bar.update(result.resumed_from)
            sessions.setdefault(strategy, []).append(result)
    if bar is not None:
        bar.close()
    results = summarise(config, sessions)
    atomic_write_json(out_dir / "results.json", results)
    write_figures(out_dir, config, sessions, results)
    print_table(results)
    print(
        f"\nwrote {out_dir}/results.json, paths.png, costs.png, learning_curves.png "
        f"in {time.perf_counter() - start:.1f} s"
    )
    if not args.no_tensorboard:
        print(f"TensorBoard: tensorboard --logdir {out_dir / 'tensorboard'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
