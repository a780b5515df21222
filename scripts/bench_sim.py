"""Benchmark the robot stack: MuJoCo step rate, K = 5 roll-outs of 3 s, kinematics per batch.

Usage: python scripts/bench_sim.py [--out runs/bench_sim.json] [--repeats 3] [--threads N]
       [--skip-sim]

Section 4 times TaskSpaceMapper.map (K = 6, T = 1200: 4 s at 300 Hz) with the lean numpy
loop against the original pytorch-kinematics loop (``_reference_loops``) in the same run,
interleaved, and reports the ratio and the largest differences of q, qd, qdd.

Prints a table and writes the figures as JSON. Times are wall-clock medians on this
machine (noisy on shared CPUs; compare ratios within one run).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import mujoco
import numpy as np
import torch

from torchdmp.robot.demo import REST_GRASP_POSITION
from torchdmp.robot.kinematics import TaskSpaceMapper
from torchdmp.robot.model import HAND_OPEN, REST_POSTURE, load_scene_model
from torchdmp.robot.simulation import MujocoExecutor

DT = 1.0 / 300.0


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def median_times(fns: dict[str, object], repeats: int) -> dict[str, float]:
    """Median wall-clock time of each function, the functions run interleaved per repeat."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(t) for name, t in times.items()}


def compare_ik_loops(k: int, n: int, repeats: int) -> dict[str, float]:
    """Old (pytorch-kinematics) vs new (lean numpy) sequential IK loop, same mapper and data."""
    mapper = TaskSpaceMapper()
    x = reach_targets(k, n)
    q0 = mapper.solve_pose(x[:, 0])
    targets = torch.cat([x[:, 1:], 2.0 * x[:, -1:] - x[:, -2:-1]], dim=1)  # as map() builds

    def reference(fn, *args):
        """fn(*args) with the loops of the original pytorch-kinematics implementation."""
        mapper._reference_loops = True
        try:
            return fn(*args)
        finally:
            mapper._reference_loops = False

    def run_map(old: bool):
        return reference(mapper.map, x, q0) if old else mapper.map(x, q0)

    old, new = run_map(True), run_map(False)
    diff = {
        f"max_abs_diff_{name}": float((getattr(new, name) - getattr(old, name)).abs().max())
        for name in ("q", "qd", "qdd", "position_error")
    }
    t = median_times(
        {
            "map_old": lambda: run_map(True),
            "map_new": lambda: run_map(False),
            "loop_old": lambda: mapper._track_reference(q0, targets),
            "loop_new": lambda: mapper._track_lean(q0, targets),
            "solve_old": lambda: reference(mapper.solve_pose, x[:, -1], q0),
            "solve_new": lambda: mapper.solve_pose(x[:, -1], q0),
        },
        repeats,
    )
    return {
        "K": k,
        "T": n,
        **{f"{name}_s": value for name, value in t.items() if not name.startswith("solve")},
        "map_speedup": t["map_old"] / t["map_new"],
        "loop_speedup": t["loop_old"] / t["loop_new"],
        "per_step_old_ms": 1e3 * t["loop_old"] / n,
        "per_step_new_ms": 1e3 * t["loop_new"] / n,
        "solve_pose_old_s": t["solve_old"],
        "solve_pose_new_s": t["solve_new"],
        "solve_pose_speedup": t["solve_old"] / t["solve_new"],
        **diff,
    }


def reach_targets(k: int, n: int) -> torch.Tensor:
    """(k, n, 3) minimum-jerk reaches from the rest position to points around the cylinder."""
    start = torch.tensor(REST_GRASP_POSITION, dtype=torch.float64)
    rng = np.random.default_rng(0)
    ends = start + torch.as_tensor(rng.uniform([-0.1, 0.1, -0.15], [0.1, 0.2, 0.1], (k, 3)))
    s = torch.linspace(0.0, 1.0, n, dtype=torch.float64)
    s = 10 * s**3 - 15 * s**4 + 6 * s**5
    return start + (ends - start)[:, None] * s[None, :, None]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("runs/bench_sim.json"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    parser.add_argument(
        "--skip-sim", action="store_true", help="only the kinematics (sections 3 and 4)"
    )
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)

    results: dict[str, object] = {
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
        "torch": torch.__version__,
        "mujoco": mujoco.__version__,
        "torch_threads": torch.get_num_threads(),
    }

    mapper = TaskSpaceMapper()
    n = round(3.0 / DT)
    if not args.skip_sim:
        # 1. raw MuJoCo step rate of the scene, arm holding the rest posture
        model = load_scene_model()
        data = mujoco.MjData(model)
        data.qpos[:7] = REST_POSTURE
        nstep = 6000
        step_time = median_time(lambda: mujoco.mj_step(model, data, nstep=nstep), args.repeats)
        results["mujoco_steps_per_s"] = nstep / step_time
        results["physics_timestep_s"] = model.opt.timestep

        # 2. K = 5 roll-outs of a 3 s trajectory (900 control steps, 3600 physics steps)
        x5 = reach_targets(5, n)
        traj5 = mapper.map(x5)
        hand = torch.tensor(HAND_OPEN, dtype=torch.float64).expand(5, n, 4)
        with MujocoExecutor() as executor:
            results["rollout_threads"] = executor.nthread
            results["rollout_K5_3s_s"] = median_time(
                lambda: executor.execute(traj5.q, traj5.qd, traj5.qdd, hand), args.repeats
            )
            q, qd, qdd = (t.numpy() for t in (traj5.q, traj5.qd, traj5.qdd))
            results["feedforward_K5_3s_s"] = median_time(
                lambda: executor.feedforward_torques(q, qd, qdd, hand.numpy()), args.repeats
            )

    # 3. kinematics: one pseudo-inverse mapping of a 3 s trajectory, and one batched FK +
    #    Jacobian evaluation, at K = 1, 5, 64
    kin: dict[str, dict[str, float]] = {}
    for k in (1, 5, 64):
        xk = reach_targets(k, n)
        q0 = mapper.solve_pose(xk[:, 0])
        qk = q0.clone()
        map_time = median_time(lambda xk=xk, q0=q0: mapper.map(xk, q0), max(1, args.repeats - 1))
        jac_time = median_time(
            lambda qk=qk: mapper.chain.jacobian_tensor(qk, ret_eef_pose=True), 50 * args.repeats
        )
        kin[str(k)] = {
            "map_3s_s": map_time,
            "per_step_ms": 1e3 * map_time / n,
            "fk_jacobian_ms": 1e3 * jac_time,
        }
    results["kinematics"] = kin

    # 4. old (pytorch-kinematics) vs new (lean numpy) IK loop, same run: K = 6, 4 s at 300 Hz
    cmp = compare_ik_loops(6, 1200, args.repeats)
    results["ik_loop_comparison"] = cmp

    print(f"{'quantity':<46}{'value':>14}")
    print("-" * 60)
    if not args.skip_sim:
        steps = results["mujoco_steps_per_s"]
        print(f"{'MuJoCo steps per second (scene, 1 thread)':<46}{steps:>14,.0f}")
        rollout, feedforward = results["rollout_K5_3s_s"], results["feedforward_K5_3s_s"]
        print(f"{'K=5 roll-outs of 3 s, executor total (s)':<46}{rollout:>14.3f}")
        print(f"{'  of which inverse dynamics (s)':<46}{feedforward:>14.3f}")
    for k, row in kin.items():
        print(f"{f'IK map of 3 s (900 steps), K={k} (s)':<46}{row['map_3s_s']:>14.3f}")
    for k, row in kin.items():
        print(f"{f'  FK+Jacobian per batch, K={k} (ms)':<46}{row['fk_jacobian_ms']:>14.3f}")
    print(
        f"IK loop, old (pytorch-kinematics) vs new (lean numpy), K=6, T=1200, "
        f"torch threads {results['torch_threads']}:"
    )
    for label, key in (
        ("map, old (s)", "map_old_s"),
        ("map, new (s)", "map_new_s"),
        ("  map speed-up (old / new)", "map_speedup"),
        ("sequential loop only, old (s)", "loop_old_s"),
        ("sequential loop only, new (s)", "loop_new_s"),
        ("  loop speed-up (old / new)", "loop_speedup"),
        ("  per step, old (ms)", "per_step_old_ms"),
        ("  per step, new (ms)", "per_step_new_ms"),
        ("solve_pose K=6, old (s)", "solve_pose_old_s"),
        ("solve_pose K=6, new (s)", "solve_pose_new_s"),
        ("  solve_pose speed-up (old / new)", "solve_pose_speedup"),
    ):
        print(f"{label:<46}{cmp[key]:>14.3f}")
    for name in ("q", "qd", "qdd", "position_error"):
        print(f"{f'  max |new - old|, {name}':<46}{cmp[f'max_abs_diff_{name}']:>14.2e}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
