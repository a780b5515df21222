"""Benchmark the robot stack: MuJoCo step rate, K = 5 roll-outs of 3 s, kinematics per batch.

Usage: python scripts/bench_sim.py [--out runs/bench_sim.json] [--repeats 3]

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
    args = parser.parse_args()

    results: dict[str, object] = {
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
        "torch": torch.__version__,
        "mujoco": mujoco.__version__,
    }

    # 1. raw MuJoCo step rate of the scene, arm holding the rest posture
    model = load_scene_model()
    data = mujoco.MjData(model)
    data.qpos[:7] = REST_POSTURE
    nstep = 6000
    step_time = median_time(lambda: mujoco.mj_step(model, data, nstep=nstep), args.repeats)
    results["mujoco_steps_per_s"] = nstep / step_time
    results["physics_timestep_s"] = model.opt.timestep

    # 2. K = 5 roll-outs of a 3 s trajectory (900 control steps, 3600 physics steps)
    mapper = TaskSpaceMapper()
    n = round(3.0 / DT)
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

    print(f"{'quantity':<46}{'value':>14}")
    print("-" * 60)
    print(
        f"{'MuJoCo steps per second (scene, 1 thread)':<46}{results['mujoco_steps_per_s']:>14,.0f}"
    )
    print(f"{'K=5 roll-outs of 3 s, executor total (s)':<46}{results['rollout_K5_3s_s']:>14.3f}")
    print(f"{'  of which inverse dynamics (s)':<46}{results['feedforward_K5_3s_s']:>14.3f}")
    for k, row in kin.items():
        print(f"{f'IK map of 3 s (900 steps), K={k} (s)':<46}{row['map_3s_s']:>14.3f}")
    for k, row in kin.items():
        print(f"{f'  FK+Jacobian per batch, K={k} (ms)':<46}{row['fk_jacobian_ms']:>14.3f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
