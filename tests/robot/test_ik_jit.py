"""The compiled IK time loop (torchdmp.robot._ik_kernel.track) against the numpy loop.

The reference is the numpy loop of the same mapper in the same process: ``map()`` with the
module's kernel set to None, or ``_track_numpy`` called directly. The kernel computes the same
equations in another order (sequential prefix products, Cholesky instead of LU, Jacobi
instead of LAPACK for s_min), so the figures agree to round-off: on these trajectories about
1e-14 rad; the tolerances below are 1e-10.
"""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import pytorch_kinematics as pk
import torch

pytest.importorskip("numba")

from torchdmp.robot import _ik_kernel, kinematics
from torchdmp.robot.kinematics import TaskSpaceMapper
from torchdmp.robot.model import arm_joint_limits, pk_joint_type_map_workaround
from torchdmp.robot.serial_chain import SerialChain

if _ik_kernel.track is None:  # numba installed, but TORCHDMP_JIT=0
    pytest.skip("compiled kernels disabled (TORCHDMP_JIT=0)", allow_module_level=True)

REST_GRASP = torch.tensor([0.0, 0.55, 0.60], dtype=torch.float64)
#: largest |kernel - numpy| accepted: q (rad), qd dt and qdd dt^2 (rad), errors (m, rad)
TOL = 1e-10


@pytest.fixture(scope="module")
def report_mapper() -> TaskSpaceMapper:
    return TaskSpaceMapper(on_unreachable="report")


def numpy_map(mapper: TaskSpaceMapper, x: torch.Tensor, monkeypatch) -> kinematics.JointTrajectory:
    """``mapper.map(x)`` through the numpy loop (the module's kernel set to None)."""
    with monkeypatch.context() as patch:
        patch.setattr(kinematics, "_track_kernel", None)
        return mapper.map(x)


def assert_agree(new, old) -> dict[str, float]:
    """Kernel (new) and numpy (old) JointTrajectory agree within TOL, flags exactly; returns
    the largest differences."""
    dt = old.dt
    diff = {
        "q": float((new.q - old.q).abs().max()),
        "qd dt": float(((new.qd - old.qd) * dt).abs().max()),
        "qdd dt^2": float(((new.qdd - old.qdd) * dt**2).abs().max()),
        "position_error": float((new.position_error - old.position_error).abs().max()),
        "orientation_error": float((new.orientation_error - old.orientation_error).abs().max()),
    }
    for name, value in diff.items():
        assert value <= TOL, (name, value)
    assert torch.equal(new.clamped, old.clamped)
    assert torch.equal(new.reachable, old.reachable)
    assert new.q.dtype == old.q.dtype and new.q.shape == old.q.shape
    return diff


def min_jerk(start, end, n: int) -> torch.Tensor:
    s = torch.linspace(0.0, 1.0, n, dtype=torch.float64)
    s = 10 * s**3 - 15 * s**4 + 6 * s**5
    start = torch.as_tensor(start, dtype=torch.float64)
    end = torch.as_tensor(end, dtype=torch.float64)
    return start + (end - start) * s[:, None]


def via_points(k: int, n_legs: int, n: int, seed: int) -> torch.Tensor:
    """(k, n_legs * n, 3) minimum-jerk paths through random points around the rest grasp."""
    rng = np.random.default_rng(seed)
    paths = []
    for _ in range(k):
        points = [REST_GRASP] + [
            REST_GRASP + torch.as_tensor(rng.uniform([-0.15, -0.1, -0.2], [0.15, 0.25, 0.15]))
            for _ in range(n_legs)
        ]
        paths.append(torch.cat([min_jerk(a, b, n) for a, b in itertools.pairwise(points)]))
    return torch.stack(paths)


def loop_inputs(mapper: TaskSpaceMapper, x: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """The (q0 (K, 7), goal (K, T, 3)) that map() hands to its time loop."""
    q0 = mapper.solve_pose(x[:, 0], iterations=50)
    targets = torch.cat([x[:, 1:], 2.0 * x[:, -1:] - x[:, -2:-1]], dim=1)
    return q0.numpy(), targets.numpy()


def singular_steps(mapper: TaskSpaceMapper, qs: np.ndarray) -> np.ndarray:
    """(K, T) the numpy loop's branch for the steps from qs[:, :-1]: True where the Cholesky
    factorisation of J J^T - eps^2 I fails (exactly the test in ``_damped_jjt``)."""
    k, n_steps = qs.shape[0], qs.shape[1] - 1
    jac, _, _ = mapper.lean_chain.jacobian(qs[:, :-1].reshape(-1, 7))
    jjt = jac @ jac.transpose(0, 2, 1) - mapper.singular_threshold**2 * np.eye(6)
    out = np.zeros(k * n_steps, dtype=bool)
    for i, a in enumerate(jjt):
        try:
            np.linalg.cholesky(a)
        except np.linalg.LinAlgError:
            out[i] = True
    return out.reshape(k, n_steps)


# --------------------------------------------------------------------------- small routines
def test_cholesky_solve_and_jacobi_eigenvalue_match_lapack():
    rng = np.random.default_rng(0)
    low, work, x = np.zeros((6, 6)), np.empty((6, 6)), np.empty(6)
    for trial in range(200):
        jac = rng.normal(size=(6, 7))
        if trial % 4 == 1:  # rank 5: J J^T singular
            jac[5] = rng.normal() * jac[0] + rng.normal() * jac[3]
        if trial % 4 == 2:  # nearly singular
            jac[5] = jac[2] + 1e-4 * rng.normal(size=7)
        if trial % 4 == 3:  # badly scaled rows
            jac *= np.array([1.0, 1.0, 1.0, 1e-3, 1e-3, 1e-3])[:, None]
        a = jac @ jac.T
        scale = np.linalg.norm(a)
        eig = np.linalg.eigvalsh(a)[0]
        assert abs(_ik_kernel.min_eigenvalue(a, work) - eig) <= 1e-14 * scale
        damped = a + 1e-6 * np.eye(6)
        assert _ik_kernel.cholesky(damped, low)
        np.testing.assert_allclose(np.tril(low), np.linalg.cholesky(damped), atol=1e-12)
        b = rng.normal(size=6)
        _ik_kernel.cholesky_solve(low, b, x)
        # backward stable (the forward error grows with the condition number, up to 1e12)
        residual = np.linalg.norm(damped @ x - b)
        assert residual <= 1e-13 * np.linalg.norm(damped) * np.linalg.norm(x)
        if trial % 4 == 0:  # well conditioned: the solution itself
            ref = np.linalg.solve(damped, b)
            np.testing.assert_allclose(x, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    # the singular-damping test: J J^T - eps^2 I is definite iff s_min^2 > eps^2
    a = np.diag([4.0, 3.0, 2.0, 1.0, 0.5, 0.01])
    assert _ik_kernel.cholesky(a - 0.005 * np.eye(6), low)
    assert not _ik_kernel.cholesky(a - 0.02 * np.eye(6), low)
    assert not _ik_kernel.cholesky(a - 0.01 * np.eye(6), low)  # s_min = eps: not definite
    assert not _ik_kernel.cholesky(np.full((6, 6), np.nan), low)
    np.testing.assert_allclose(_ik_kernel.min_eigenvalue(a, work), 0.01, rtol=1e-15)


# --------------------------------------------------------------------------- one step
def test_one_kernel_step_equals_the_numpy_step_in_both_damping_branches(report_mapper):
    m = report_mapper
    lo, hi = arm_joint_limits()
    rng = np.random.default_rng(5)
    q = rng.uniform(lo, hi, (64, 7))
    q[:8, 3] = 0.0  # elbow straight: J loses rank (extra singular damping)
    q[8:16, 5] = 0.0  # wrist axes J5 and J7 aligned
    q[16:24] = np.clip(q[16:24], lo + 0.05, hi - 0.05)  # inside the limit zones
    q[16:20, 0] = lo[0] + 0.01
    q[20:24, 1] = hi[1] - 0.01
    pos, _ = m.lean_chain.forward(q)
    target = pos + rng.normal(scale=2e-3, size=(64, 3))
    qs, unclipped, singular = m._track_compiled(q, target[:, None])
    const = m._loop_constants()
    qd = m._step_velocity_lean(q, target, m.dt, const)
    # the random postures face any way: R_des is far off and qd large (up to ~1e3 rad/s)
    scale = float(np.abs(qd).max())
    np.testing.assert_array_equal(qs[:, 0], q)
    np.testing.assert_allclose((unclipped[:, 1] - q) / m.dt, qd, rtol=0, atol=1e-12 * scale)
    step = q + qd * m.dt
    clipped = np.clip(step, lo, hi)
    np.testing.assert_allclose(qs[:, 1], clipped, rtol=0, atol=1e-12 * scale * m.dt)
    assert 0 < int((clipped != step).any(axis=1).sum()) < 64
    assert 0 < int(singular.sum()) < 64  # both branches are exercised
    np.testing.assert_array_equal(singular, singular_steps(m, qs))
    assert bool(singular[:8].all())


# --------------------------------------------------------------------------- whole map() calls
def test_map_agrees_on_the_pick_and_place_initial_trajectories(monkeypatch):
    from torchdmp.tasks.pick_and_place import PickAndPlace, PickAndPlaceConfig, make_sequence

    config = PickAndPlaceConfig()
    world = PickAndPlace(config, nthread=1)
    try:
        out, _ = world.rollout(make_sequence(config, world.geometry))
    finally:
        world.executor.close()
    path = out.positions[..., :3]  # (1, T, 3), T ~ 2025
    assert path.shape[0] == 1 and path.shape[1] > 1500
    # K = 6: the initial path and five smooth perturbations of it (as exploration makes)
    bump = torch.sin(torch.linspace(0.0, np.pi, path.shape[1], dtype=torch.float64)) ** 2
    amp = torch.as_tensor(np.random.default_rng(1).normal(scale=0.01, size=(6, 3)))
    amp[0] = 0.0
    x = path + amp[:, None, :] * bump[None, :, None]  # (6, T, 3)
    new, old = world.mapper.map(x), numpy_map(world.mapper, x, monkeypatch)
    assert bool(old.reachable.all())
    assert_agree(new, old)


def test_map_agrees_on_random_reachable_trajectories(report_mapper, monkeypatch):
    x = via_points(6, 3, 150, seed=2)  # (6, 450, 3)
    new, old = report_mapper.map(x), numpy_map(report_mapper, x, monkeypatch)
    assert int(old.reachable.sum()) >= 4
    assert float(old.qd.abs().max()) > 0.5  # the arm moves
    assert_agree(new, old)


def test_map_agrees_when_joints_hit_their_limits(report_mapper, monkeypatch):
    # below the body the wrist runs into its limits (J6 low, J2 high: clipped for many
    # steps); far to the side J1 and J5 stop at their upper limits; a rest posture near J6's
    # lower limit with a long downward line works inside a limit's repulsion zone
    start = torch.tensor([0.0, 0.70, 0.45], dtype=torch.float64)
    x = torch.stack(
        [
            min_jerk(REST_GRASP, [0.0, 0.45, -0.15], 300),
            min_jerk(REST_GRASP, [-0.5, 0.0, 0.5], 300),
            min_jerk(start, start + torch.tensor([0.0, -0.05, -0.35]), 300),
        ]
    )
    new, old = report_mapper.map(x), numpy_map(report_mapper, x, monkeypatch)
    assert old.clamp_count[:2].min() > 100
    lo, hi = arm_joint_limits()
    q = old.q.numpy()
    assert np.sum(q[:2] == lo) > 100 and np.sum(q[:2] == hi) > 100  # both ends of the clip
    zone = report_mapper.limit_zone
    assert np.any((q[2] < lo + zone) | (q[2] > hi - zone))
    assert_agree(new, old)


def test_map_agrees_with_overlapping_limit_zones(monkeypatch):
    # w = 1.8 rad is wider than half of some joints' range: the other push formula
    mapper = TaskSpaceMapper(limit_zone=1.8, on_unreachable="report")
    assert not mapper._loop_constants().zones_disjoint
    x = via_points(2, 2, 150, seed=3)
    assert_agree(mapper.map(x), numpy_map(mapper, x, monkeypatch))


def test_map_agrees_through_a_near_singular_configuration(report_mapper, monkeypatch):
    # out to the stretched arm (s_min -> 0, J4 -> 0) and back: the singular damping is active
    far = torch.tensor([0.0, 1.0, 0.6], dtype=torch.float64)
    x = torch.cat([min_jerk(REST_GRASP, far, 300), min_jerk(far, REST_GRASP, 300)])[None]
    new, old = report_mapper.map(x), numpy_map(report_mapper, x, monkeypatch)
    assert_agree(new, old)
    # the branch was taken, by both loops at the same steps
    q0, goal = loop_inputs(report_mapper, x)
    qs, _, singular = report_mapper._track_compiled(q0, goal)
    qs_np, _ = report_mapper._track_numpy(q0, goal)
    np.testing.assert_allclose(qs, qs_np, rtol=0, atol=TOL)
    assert int(singular.sum()) > 50
    np.testing.assert_array_equal(singular, singular_steps(report_mapper, qs_np))
    s_min = np.linalg.svd(report_mapper.lean_chain.jacobian(qs_np[0])[0], compute_uv=False)[:, -1]
    assert float(s_min.min()) < 0.5 * report_mapper.singular_threshold


@pytest.mark.parametrize(
    ("end", "n_agree"), [([0.0, 1.6, 0.6], 140), ([0.0, 0.3, 0.3], 200)], ids=["far", "inside"]
)
def test_unreachable_targets_agree_until_the_arm_runs_out_of_reach(
    report_mapper, monkeypatch, end, n_agree
):
    # beyond reach (far), or so close to the shoulder that most joints are clipped (inside),
    # the loop is chaotic: the numpy loop itself moves by radians when the target moves by
    # 1e-15 m. Both loops agree while the target is reachable, and report the same.
    x = min_jerk(REST_GRASP, end, 300)[None]
    new, old = report_mapper.map(x), numpy_map(report_mapper, x, monkeypatch)
    nudged = x.clone()
    nudged[:, n_agree // 2 :, 0] += 1e-15
    old_nudged = numpy_map(report_mapper, nudged, monkeypatch)
    assert float((old_nudged.q - old.q).abs().max()) > 1e-3
    agree = slice(0, n_agree)
    np.testing.assert_allclose(new.q[:, agree].numpy(), old.q[:, agree].numpy(), rtol=0, atol=TOL)
    assert torch.equal(new.clamped[:, agree], old.clamped[:, agree])
    assert new.reachable.tolist() == old.reachable.tolist() == [False]
    lo, hi = arm_joint_limits()
    assert torch.isfinite(new.qdd).all()
    assert np.all(new.q.numpy() >= lo) and np.all(new.q.numpy() <= hi)


def test_batch_rows_equal_single_roll_outs_bit_for_bit(report_mapper):
    x = torch.cat(
        [via_points(3, 2, 100, seed=4), min_jerk(REST_GRASP, [0.0, 0.45, -0.15], 200)[None]]
    )
    q0, goal = loop_inputs(report_mapper, x)
    qs, unclipped, singular = report_mapper._track_compiled(q0, goal)
    for i in range(len(x)):
        alone = report_mapper._track_compiled(q0[i : i + 1], goal[i : i + 1])
        np.testing.assert_array_equal(alone[0], qs[i : i + 1])
        np.testing.assert_array_equal(alone[1], unclipped[i : i + 1])
        np.testing.assert_array_equal(alone[2], singular[i : i + 1])


def test_general_joint_axes(monkeypatch):
    # a 7-joint chain with tilted axes and rotated links: the kernel's z_i = R(P_i) a_i path
    xml = """<mujoco><worldbody><body name="base">
      <body name="l1" pos="0 0 0.3" quat="0.9 0.1 0.3 0.2"><joint name="j1" axis="1 0 0"/>
       <geom size="0.05"/>
       <body name="l2" pos="0.2 0.1 0"><joint name="j2" axis="0 1 1"/><geom size="0.05"/>
        <body name="l3" pos="0 0.25 0.1" quat="0.7 0 0.7 0"><joint name="j3" axis="0 0 -1"/>
         <geom size="0.05"/>
         <body name="l4" pos="0.1 0 0.2"><joint name="j4" axis="0.3 -0.8 0.5"/>
          <geom size="0.05"/>
          <body name="l5" pos="0 0.1 0.15"><joint name="j5" axis="1 1 0"/><geom size="0.05"/>
           <body name="l6" pos="0.1 0.05 0"><joint name="j6" axis="0 -1 0.2"/>
            <geom size="0.05"/>
            <body name="l7" pos="0 0 0.1"><joint name="j7" axis="0.2 0.1 1"/>
             <geom size="0.05"/><site name="tip" pos="0.05 0.02 0.1" quat="0.5 0.5 0.5 0.5"/>
      </body></body></body></body></body></body></body></body></worldbody></mujoco>"""
    with pk_joint_type_map_workaround():
        chain = pk.SerialChain(pk.build_chain_from_mjcf(xml), "tip").to(dtype=torch.float64)
    mapper = TaskSpaceMapper(on_unreachable="report")
    lean = SerialChain(chain)
    assert not lean._z_axes and lean.n_joints == 7
    mapper.lean_chain = lean
    lo, hi = arm_joint_limits()
    q_start = 0.5 * (lo + hi) + 0.1
    # targets: the tip along a smooth joint-space path; R_des: the tip's rotation at the start
    s = np.linspace(0.0, 1.0, 300)[:, None]
    q_path = q_start + 0.3 * np.sin(np.pi * s) * np.linspace(-1.0, 1.0, 7)
    goal, _ = lean.forward(q_path)
    mapper.orientation = torch.as_tensor(lean.forward(q_start[None])[1][0])
    qs, unclipped, _ = mapper._track_compiled(q_start[None], goal[None])
    qs_np, unclipped_np = mapper._track_numpy(q_start[None], goal[None])
    assert float(np.abs(qs_np[0, -1] - qs_np[0, 0]).max()) > 0.05  # it moves
    np.testing.assert_allclose(qs, qs_np, rtol=0, atol=TOL)
    np.testing.assert_allclose(unclipped, unclipped_np, rtol=0, atol=TOL)
    track_pos, _ = lean.forward(qs[0, 1:])
    assert float(np.abs(track_pos - goal).max()) < 1e-3  # and tracks the targets


# --------------------------------------------------------------------------- wiring
def test_map_uses_the_kernel_in_float64_only(monkeypatch):
    calls = []
    kernel = kinematics._track_kernel

    def counting(*args):
        calls.append(args[1].shape)
        return kernel(*args)

    monkeypatch.setattr(kinematics, "_track_kernel", counting)
    x = via_points(2, 1, 50, seed=5)
    TaskSpaceMapper(on_unreachable="report").map(x)
    assert calls == [(2, 50, 3)]
    mapper32 = TaskSpaceMapper(dtype=torch.float32, on_unreachable="report")
    traj32 = mapper32.map(x.float())
    assert len(calls) == 1  # float32: the numpy loop
    assert traj32.q.dtype == torch.float32 and bool(torch.isfinite(traj32.q).all())


def test_torchdmp_jit_0_runs_the_numpy_loop():
    code = (
        "from torchdmp.robot import kinematics as k; import torch; "
        "x = torch.zeros(1, 20, 3, dtype=torch.float64) + torch.tensor([0.0, 0.55, 0.6]); "
        "t = k.TaskSpaceMapper().map(x); "
        "print(k._track_kernel is None, bool(t.reachable.all()))"
    )
    env = {**os.environ, "TORCHDMP_JIT": "0"}
    result = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=env,
        check=True,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert result.stdout.split() == ["True", "True"]


def test_compiled_end_poses_equal_pytorch_kinematics(report_mapper) -> None:
    """The error report's FK (compiled lean chain) against pytorch-kinematics' own FK, and
    against the numpy lean chain."""
    mapper = report_mapper
    gen = torch.Generator().manual_seed(3)
    lo, hi = (torch.as_tensor(v, dtype=torch.float64) for v in arm_joint_limits())
    q = lo + (hi - lo) * torch.rand(4, 50, 7, generator=gen, dtype=torch.float64)
    pos, rot = mapper._lean_forward(q)
    ref_pos, ref_rot = mapper.forward(q)
    assert pos.shape == (4, 50, 3) and rot.shape == (4, 50, 3, 3)
    torch.testing.assert_close(pos, ref_pos, rtol=0.0, atol=1e-12)
    torch.testing.assert_close(rot, ref_rot, rtol=0.0, atol=1e-12)
    np_pos, np_rot = mapper.lean_chain.forward(q.reshape(-1, 7).numpy())
    assert np.abs(pos.reshape(-1, 3).numpy() - np_pos).max() < 1e-14
    assert np.abs(rot.reshape(-1, 3, 3).numpy() - np_rot).max() < 1e-14
