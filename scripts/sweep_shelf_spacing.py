"""The cupboard's shelf spacing as a variable: the four strategies moving up, per spacing.

For each spacing (the centre shelf and the cylinder stay where they are, the others move; see
:class:`torchdmp.robot.scene.SceneLayout`) it first checks that the initial policy can reach
the target shelf, then runs ``torchdmp-pick-and-place --experiments up-shape up-goal up-greedy
up-hierarchical`` there, and reports per spacing and strategy the final cost (mean with a
95 % bootstrap interval, median), hierarchical against shape only (Mann–Whitney U), the F1
trend (Wilcoxon signed-rank; the paper: grasp lower to go up) and the share of the
transport with avoidance active (the paper's red segments). Each spacing keeps its own
resumable run under ``--out``: a killed sweep continues where it stopped.

    python scripts/sweep_shelf_spacing.py --out runs/shelf_sweep
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from torchdmp.tasks import cli

STRATEGIES = ("up-shape", "up-goal", "up-greedy", "up-hierarchical")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=cli.HelpFormatter
    )
    p.add_argument("--out", type=Path, default=Path("runs/shelf_sweep"), help="output folder")
    p.add_argument(
        "--spacings",
        type=cli.positive_float,
        nargs="+",
        default=[0.35, 0.375, 0.40, 0.45, 0.50],
        metavar="M",
        help="shelf spacings (m); those whose target shelf the arm cannot reach are reported "
        "and skipped",
    )
    p.add_argument(
        "--seeds", type=cli.seed, nargs="+", default=list(range(10)), metavar="SEED",
        help="one session per seed, strategy and spacing",
    )  # fmt: skip
    p.add_argument("--updates", type=cli.integer(1), default=12, help="PI² updates per session")
    p.add_argument(
        "--default-run",
        type=Path,
        default=None,
        help="a finished torchdmp-pick-and-place run with the default settings: its sessions "
        "of these seeds stand for the shipped spacing (0.35 m) instead of running them again",
    )
    p.add_argument(
        "--jobs", type=cli.integer(1), default=2, help="sessions run in parallel processes"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def reachable(spacing: float) -> dict:
    """Whether the initial policy moving up is executable at ``spacing`` (IK within 1 cm)."""
    from torchdmp.tasks.pick_and_place import PickAndPlace, PickAndPlaceConfig, make_sequence

    config = PickAndPlaceConfig(shelf_spacing=spacing)
    world = PickAndPlace(config)
    outcome = world.run(make_sequence(config, world.geometry), end_at_rest=False)
    world.executor.close()
    return {
        "target_top_m": world.geometry.target_top,
        "initial_policy_executable": bool(outcome.executable[0]),
    }


def _only(e: dict, seeds: list[int]) -> dict:
    """An experiment's per-session lists restricted to ``seeds`` (in their order)."""
    from torchdmp.tasks import statistics as st

    idx = [e["seeds"].index(s) for s in seeds]
    out = dict(e)
    out["seeds"] = list(seeds)
    out["final_totals"] = [e["final_totals"][i] for i in idx]
    out["features"] = {k: [v[i] for i in idx] for k, v in e["features"].items()}
    out["outcomes"] = {k: [v[i] for i in idx] for k, v in e["outcomes"].items()}
    out["avoidance_active_fraction"] = [e["avoidance_active_fraction"][i] for i in idx]
    out["statistics"] = st.summary(out["final_totals"])
    out["standing"] = f"{sum(out['outcomes']['standing'])}/{len(idx)}"
    return out


def summarise(results: dict, seeds: list[int]) -> dict:
    from torchdmp.tasks import statistics as st

    ex = {n: _only(results["experiments"][n], seeds) for n in STRATEGIES}
    out: dict = {}
    for name in STRATEGIES:
        e = ex[name]
        f1 = [c[-1] - c[0] for c in e["features"]["F1"]]
        active = [v for v in e.get("avoidance_active_fraction", []) if v is not None]
        out[name] = {
            "final": e["statistics"],
            "standing": e["standing"],
            "F1_trend": st.trend(f1, -1),
            "avoidance_active_fraction": sum(active) / len(active) if active else None,
        }
    h, s = ex["up-hierarchical"]["final_totals"], ex["up-shape"]["final_totals"]
    out["hierarchical_vs_shape_p"] = st.rank_test(h, s)
    return out


def figures(out_dir: Path, sweep: dict) -> None:
    from torchdmp.tasks.figures import plt

    ran = [s for s in sweep["spacings"] if sweep["spacings"][s].get("strategies")]
    if not ran:
        return
    x = [float(s) * 100 for s in ran]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for i, name in enumerate(STRATEGIES):
        means, lo, hi = [], [], []
        for s in ran:
            f = sweep["spacings"][s]["strategies"][name]["final"]
            means.append(f["mean"])
            lo.append(f["mean"] - f["interval_95"][0])
            hi.append(f["interval_95"][1] - f["mean"])
        ax1.errorbar([v + 0.3 * (i - 1.5) for v in x], means, yerr=[lo, hi], marker="o",
                     capsize=3, label=name.removeprefix("up-"))  # fmt: skip
        f1 = [sweep["spacings"][s]["strategies"][name]["F1_trend"]["median_change"] for s in ran]
        ax2.plot(x, [1000 * v for v in f1], marker="o", label=name.removeprefix("up-"))
    ax1.set_xlabel("shelf spacing (cm)")
    ax1.set_ylabel("final cost, mean and 95 % interval")
    ax1.legend(fontsize=8)
    ax2.axhline(0.0, color="0.6", lw=0.8)
    ax2.set_xlabel("shelf spacing (cm)")
    ax2.set_ylabel("F1: median change of the grasp height (mm)")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "shelf_sweep.png", dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    from torchdmp.exceptions import InvalidArgumentError
    from torchdmp.robot.scene import SceneLayout
    from torchdmp.tasks import reproduce_pick_and_place as rpp

    for s in args.spacings:
        try:
            SceneLayout(s)
        except InvalidArgumentError as err:
            parser().error(f"--spacings: {err}")
    t0 = time.perf_counter()
    sweep: dict = {"seeds": args.seeds, "spacings": {}}
    for s in args.spacings:
        key = f"{s:.3f}"
        entry = reachable(s)
        sweep["spacings"][key] = entry
        if not entry["initial_policy_executable"]:
            print(f"shelf spacing {s} m: the upper shelf (top at {entry['target_top_m']:.3f} m) "
                  "is out of the arm's reach with the fixed hand orientation; skipped",
                  file=sys.stderr)  # fmt: skip
            continue
        w = time.perf_counter()
        reuse = args.default_run is not None and SceneLayout(s).is_default
        if reuse:
            results = json.loads((args.default_run / "results.json").read_text())
            missing = [
                x for n in STRATEGIES for x in args.seeds
                if x not in results["experiments"].get(n, {}).get("seeds", [])
            ]  # fmt: skip
            if missing or results["config"]["n_updates"] != args.updates:
                parser().error(
                    f"--default-run: {args.default_run} lacks sessions of these seeds and "
                    "updates for the four strategies moving up"
                )
            print(f"shelf spacing {s} m: the sessions of {args.default_run}", file=sys.stderr)
            entry["strategies"] = summarise(results, args.seeds)
            entry["source"] = str(args.default_run)
            entry["wall_s"] = time.perf_counter() - w
            continue
        run_dir = args.out / f"spacing_{round(s * 1000)}mm"
        argv_run = [
            "--out", str(run_dir), "--experiments", *STRATEGIES,
            "--seeds", *map(str, args.seeds), "--shelf-spacing", str(s),
            "--updates", str(args.updates),
            "--jobs", str(args.jobs), "--no-video", "--no-tensorboard",
        ]  # fmt: skip
        if args.no_progress:
            argv_run.append("--no-progress")
        code = rpp.main(argv_run)
        if code:
            return code
        results = json.loads((run_dir / "results.json").read_text())
        entry["strategies"] = summarise(results, args.seeds)
        entry["wall_s"] = time.perf_counter() - w
    sweep["wall_s"] = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "shelf_sweep.json").write_text(json.dumps(sweep, indent=1))
    figures(args.out, sweep)
    print(markdown(sweep))
    print(f"wrote {args.out / 'shelf_sweep.json'}, shelf_sweep.png", file=sys.stderr)
    return 0


def markdown(sweep: dict) -> str:
    lines = [
        "| spacing (cm) | strategy | final cost, mean [95 % interval] | median | standing "
        "| F1 median change (mm), p, verdict | avoidance active |",
        "|---:|---|---|---:|---:|---|---:|",
    ]
    for key, entry in sweep["spacings"].items():
        cm = float(key) * 100
        if not entry.get("strategies"):
            lines.append(f"| {cm:g} | (out of reach) | | | | | |")
            continue
        for name in STRATEGIES:
            r = entry["strategies"][name]
            f, t = r["final"], r["F1_trend"]
            lines.append(
                f"| {cm:g} | {name.removeprefix('up-')} | {f['mean']:.3f} "
                f"[{f['interval_95'][0]:.3f}, {f['interval_95'][1]:.3f}] | {f['median']:.3f} "
                f"| {r['standing']} | {1000 * t['median_change']:+.1f}, {t['p']:.3f}, "
                f"{t['verdict']} | {100 * (r['avoidance_active_fraction'] or 0):.0f} % |"
            )
        lines.append(
            f"| {cm:g} | hierarchical vs shape only | Mann–Whitney p = "
            f"{entry['strategies']['hierarchical_vs_shape_p']:.3f} | | | | |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
