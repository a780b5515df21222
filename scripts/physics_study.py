"""Which physics settings simulate pick-and-place faithfully, and what each costs.

Maps a fixed set of policies to joint space once (the initial policies, the learned ones of a
reproduction run found under ``--learned``, and ``--noisy-seeds`` PI² exploration batches per
direction), simulates exactly those joint references with every physics setting, and reports
against a 1/2400 s reference: agreement of the outcomes (held, placed, standing), the final
object pose, each cost component of Eq. 25, MuJoCo's CPU seconds, and the joint torques
against Barrett's limits. A setting is faithful if it flips no more outcomes against the
reference than the 1/1200 s setting does. Also logs the heights of the hand–cylinder contacts
on the cylinder (``--contact-policies`` policies, one step at a time), which decide whether
the capsule proxy touches where the cylinder does.

    python scripts/physics_study.py --learned runs/pick_and_place --out runs/physics_study
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

from torchdmp.tasks import cli

#: name -> PhysicsSettings arguments, and "end_at_rest"
VARIANTS: dict[str, dict] = {
    "reference": {"timestep": 1 / 2400},
    "h1200": {"timestep": 1 / 1200},
    "h1200-noslip0": {"timestep": 1 / 1200, "noslip_iterations": 0},
    "h1200-proxy": {"timestep": 1 / 1200, "hand_proxy": True},
    "h1200-sleep": {"timestep": 1 / 1200, "sleep": True},
    "h1200-rest": {"timestep": 1 / 1200, "end_at_rest": True},
    "h1200-shifted": {"timestep": 1 / 1200, "object_shift": 1e-6},
    "h600": {"timestep": 1 / 600},
    "h600-noslip0": {"timestep": 1 / 600, "noslip_iterations": 0},
    "h600-proxy": {"timestep": 1 / 600, "hand_proxy": True},
    "h600-proxy-rest": {"timestep": 1 / 600, "hand_proxy": True, "end_at_rest": True},
    "h300": {"timestep": 1 / 300},
}
BASELINE = "h1200"


def variant(name: str):
    """The PhysicsSettings, end-at-rest flag and cylinder shift (m) of a variant."""
    from torchdmp.robot.physics import PhysicsSettings

    settings = dict(VARIANTS[name])
    rest = bool(settings.pop("end_at_rest", False))
    shift = float(settings.pop("object_shift", 0.0))
    return PhysicsSettings(**settings), rest, shift


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=Path("runs/physics_study"), help="output folder")
    p.add_argument(
        "--learned",
        type=Path,
        default=None,
        help="folder of a torchdmp-pick-and-place run whose session checkpoints give the "
        "learned policies (none: initial and noisy policies only)",
    )
    p.add_argument(
        "--noisy-seeds", type=cli.integer(0), default=25, help="exploration batches per direction"
    )
    p.add_argument("--rollouts", type=cli.integer(2), default=5, help="K of each noisy batch")
    p.add_argument(
        "--variants",
        nargs="+",
        choices=list(VARIANTS),
        default=list(VARIANTS),
        metavar="VARIANT",
        help=f"physics settings, from {' '.join(VARIANTS)} (reference is always run)",
    )
    p.add_argument(
        "--contact-policies",
        type=cli.integer(0),
        default=8,
        help="policies (initial and learned first) whose contact heights are logged",
    )
    p.add_argument("--threads", type=cli.integer(1), default=None, help="MuJoCo threads")
    p.add_argument(
        "--timing-repeats",
        type=cli.integer(0),
        default=3,
        help="also time every setting on the initial and learned policies and two noisy "
        "batches with one MuJoCo thread, interleaved, this many times (the least CPU time "
        "counts; 0: skip)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.learned is not None and not args.learned.is_dir():
        parser().error(f"--learned: {args.learned} is not a folder")
    import numpy as np

    from torchdmp.robot.model import WAM_TORQUE_LIMITS
    from torchdmp.robot.physics import PhysicsSettings
    from torchdmp.tasks.physics_study import (
        compare,
        contact_heights,
        flipped,
        gravity_load,
        more_flips_p,
        policy_batches,
        simulate,
    )
    from torchdmp.tasks.pick_and_place import PickAndPlaceConfig

    config = PickAndPlaceConfig()
    t0 = time.perf_counter()
    batches = policy_batches(
        config, learned=args.learned, noisy_seeds=args.noisy_seeds, n_rollouts=args.rollouts
    )
    n = sum(b.q.shape[0] for b in batches)
    counts = {
        k: sum(b.q.shape[0] for b in batches if b.label == k)
        for k in ("initial", "learned", "noisy")
    }
    print(f"policy set: {n} roll-outs {counts} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    names = ["reference"] + [v for v in args.variants if v != "reference"]
    sims, rows = {}, {}
    for name in names:
        physics, rest, shift = variant(name)
        res, cpu, wall = simulate(
            batches, physics, config, nthread=args.threads, end_at_rest=rest, object_shift=shift
        )
        sims[name] = res
        peak = np.concatenate([r.peak_torque for r in res])  # (N, 7)
        over = np.concatenate([r.over_torque_limit for r in res])
        rows[name] = {
            "physics": physics.to_dict(),
            "end_at_rest": rest,
            "object_shift_m": shift,
            "label": physics.label()
            + (", end at rest" if rest else "")
            + (f", cylinder start moved {shift * 1e6:g} µm" if shift else ""),
            "ended_early": int(sum(int(r.ended_early.sum()) for r in res)),
            "mujoco_cpu_s": cpu,
            "mujoco_wall_s": wall,
            "cpu_s_per_rollout": cpu / n,
            "diverged": int(sum(int(r.diverged.sum()) for r in res)),
            "peak_torque_max": peak.max(axis=0).tolist(),
            "peak_torque_median": np.median(peak, axis=0).tolist(),
            "rollouts_over_torque_limit": int((over > 0).sum()),
            "samples_over_torque_limit_median": float(np.median(over)),
            "vs_reference": compare(sims["reference"], res),
        }
        print(
            f"{name:>14}: {physics.label():<24} CPU {cpu:7.1f} s, "
            f"{rows[name]['vs_reference']['flips']} outcome flips vs the reference",
            file=sys.stderr,
        )
    base_flips = rows[BASELINE]["vs_reference"]["flips"] if BASELINE in rows else None
    for name, row in rows.items():
        row["cost_vs_baseline"] = (
            row["mujoco_cpu_s"] / rows[BASELINE]["mujoco_cpu_s"] if BASELINE in rows else None
        )
        row["vs_baseline"] = compare(sims[BASELINE], sims[name]) if BASELINE in sims else None
        if BASELINE in sims:
            ref = sims["reference"]
            row["more_flips_than_baseline_p"] = more_flips_p(
                flipped(ref, sims[name]), flipped(ref, sims[BASELINE])
            )
        row["faithful"] = None if base_flips is None else row["vs_reference"]["flips"] <= base_flips
    if args.timing_repeats:
        timing_set = [b for b in batches if b.label != "noisy"]
        timing_set += [b for b in batches if b.label == "noisy"][:2]
        m = sum(b.q.shape[0] for b in timing_set)
        best: dict[str, float] = {}
        for _ in range(args.timing_repeats):
            for name in names:
                physics, rest, shift = variant(name)
                _, cpu, _ = simulate(
                    timing_set, physics, config, nthread=1, end_at_rest=rest, object_shift=shift
                )
                best[name] = min(best.get(name, math.inf), cpu)
        for name in names:
            rows[name]["cpu_s_per_rollout_one_thread"] = best[name] / m
            rows[name]["one_thread_vs_baseline"] = best[name] / best.get(BASELINE, math.nan)
        print(f"timed on {m} roll-outs, one thread, {args.timing_repeats} repeats", file=sys.stderr)
    heights = {}
    chosen = [b for b in batches if b.label != "noisy"][: args.contact_policies]
    if chosen:
        z, timers = contact_heights(chosen, PhysicsSettings(), config)
        half = 0.15
        heights = {
            "policies": len(chosen),
            "contacts": int(z.size),
            "min_m": float(z.min()) if z.size else None,
            "max_m": float(z.max()) if z.size else None,
            "proxy_side_half_length_m": half - 0.04,
            "outside_proxy_side": int((np.abs(z) > half - 0.04 + 1e-6).sum()),
            "mujoco_timers_us_per_step": timers,
        }
        print(f"contact heights: {heights}", file=sys.stderr)
    initial = batches[0]  # the initial policy moving up: its joints where the hand closes
    grasp = initial.q[0, initial.rollout[0].n_samples - 1].numpy()
    load = gravity_load(grasp, "wam_j2")
    print(f"J2 gravity load at the grasp (N m): {load}", file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    result = {
        "j2_gravity_load_at_grasp_Nm": load,
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "rollouts": n,
        "policy_set": counts,
        "torque_limits": list(WAM_TORQUE_LIMITS),
        "variants": rows,
        "contact_heights": heights,
        "wall_s": time.perf_counter() - t0,
    }
    (args.out / "physics_study.json").write_text(json.dumps(result, indent=1))
    (args.out / "physics_study.md").write_text(markdown(result))
    print(markdown(result))
    print(f"wrote {args.out / 'physics_study.json'}", file=sys.stderr)
    return 0


def markdown(result: dict) -> str:
    rows = result["variants"]
    lines = [
        f"{result['rollouts']} roll-outs {result['policy_set']}; "
        "outcomes against the 1/2400 s reference",
        "",
        "| physics | MuJoCo CPU s | × 1/1200 s | CPU ms per roll-out, 1 thread | × 1/1200 s "
        "| held flips | placed flips | standing flips "
        "| roll-outs flipped | p (more than 1/1200 s) | flips against 1/1200 s "
        "| final position Δ (m), median / max | total cost Δ, mean / max | faithful |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---|",
    ]
    for row in rows.values():
        v = row["vs_reference"]
        ratio = row["cost_vs_baseline"]
        pos, cost = v["final_position_diff_m"], v["cost_total_diff"]
        lines.append(
            f"| {row['label']} | {row['mujoco_cpu_s']:.1f} | {ratio:.2f} "
            f"| {1e3 * row.get('cpu_s_per_rollout_one_thread', math.nan):.0f} "
            f"| {row.get('one_thread_vs_baseline', math.nan):.2f} | {v['held_flips']} "
            f"| {v['placed_flips']} | {v['standing_flips']} | {v['rollouts_flipped']} "
            f"| {row.get('more_flips_than_baseline_p', float('nan')):.2f} "
            f"| {row['vs_baseline']['flips'] if row['vs_baseline'] else '-'} "
            f"| {pos['median']:.4f} / {pos['max']:.4f} "
            f"| {cost['mean']:.4f} / {cost['max']:.3f} | {'yes' if row['faithful'] else 'no'} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
