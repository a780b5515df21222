"""Physics settings: validation, what they change in the model, the hand proxy's geometry
(against MuJoCo's own distance queries), ending at rest, and the torque report."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from torchdmp.assets import model_path
from torchdmp.exceptions import InvalidArgumentError
from torchdmp.robot.demo import pick_and_place_motion
from torchdmp.robot.model import WAM_TORQUE_LIMITS
from torchdmp.robot.physics import OBJECT_GEOM, PROXY_GEOM, PhysicsSettings
from torchdmp.robot.scene import UPPER_SHELF
from torchdmp.robot.simulation import MujocoExecutor

SCENE = str(model_path("scene"))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"timestep": 0.0}, "timestep"),
        ({"timestep": math.nan}, "timestep"),
        ({"timestep": "fast"}, "timestep"),
        ({"noslip_iterations": -1}, "noslip_iterations"),
        ({"noslip_iterations": 1.5}, "noslip_iterations"),
        ({"hand_proxy": 1}, "hand_proxy"),
        ({"sleep": "yes"}, "sleep"),
    ],
)
def test_bad_settings_name_the_argument(kwargs, name):
    with pytest.raises(InvalidArgumentError, match=name):
        PhysicsSettings(**kwargs)


def test_substeps_need_a_whole_multiple():
    assert PhysicsSettings(timestep=1 / 600).substeps(1 / 300) == 2
    assert PhysicsSettings(timestep=1 / 2400).substeps(1 / 300) == 8
    with pytest.raises(InvalidArgumentError, match="multiple"):
        PhysicsSettings(timestep=1 / 700).substeps(1 / 300)
    with pytest.raises(InvalidArgumentError, match="control_dt"):
        MujocoExecutor(control_dt=1 / 300, physics=PhysicsSettings(timestep=1 / 250))
    with pytest.raises(InvalidArgumentError, match="physics"):
        MujocoExecutor(physics={"timestep": 1 / 600})  # type: ignore[arg-type]


def test_settings_reach_the_model_and_the_default_equals_the_scene_file():
    plain = mujoco.MjModel.from_xml_path(SCENE)
    default = PhysicsSettings().build(SCENE)
    assert default.opt.timestep == plain.opt.timestep
    assert default.opt.noslip_iterations == plain.opt.noslip_iterations
    for field in ("body_mass", "body_inertia", "geom_size", "actuator_gainprm", "dof_damping"):
        assert np.array_equal(getattr(default, field), getattr(plain, field)), field
    other = PhysicsSettings(timestep=1 / 300, noslip_iterations=0, sleep=True).build(SCENE)
    assert other.opt.timestep == pytest.approx(1 / 300)
    assert other.opt.noslip_iterations == 0
    assert other.opt.enableflags & int(mujoco.mjtEnableBit.mjENBL_SLEEP)


def _collide(m: mujoco.MjModel, a: int, b: int) -> bool:
    """MuJoCo's contype/conaffinity rule for a geom pair."""
    return bool(
        (m.geom_contype[a] & m.geom_conaffinity[b]) or (m.geom_contype[b] & m.geom_conaffinity[a])
    )


def test_the_proxy_keeps_the_object_and_splits_its_contacts():
    plain, proxied = (
        mujoco.MjModel.from_xml_path(SCENE),
        PhysicsSettings(hand_proxy=True).build(SCENE),
    )
    body = plain.body("object").id
    assert proxied.body_mass[body] == plain.body_mass[body]
    assert np.array_equal(proxied.body_inertia[body], plain.body_inertia[body])
    assert np.array_equal(proxied.body_ipos[body], plain.body_ipos[body])
    cyl, cap = proxied.geom(OBJECT_GEOM).id, proxied.geom(PROXY_GEOM).id
    radius, half = plain.geom(OBJECT_GEOM).size[:2]
    assert proxied.geom_type[cap] == mujoco.mjtGeom.mjGEOM_CAPSULE
    assert proxied.geom_size[cap][:2] == pytest.approx([radius, half - radius])
    robot = [
        g
        for g in range(proxied.ngeom)
        if proxied.body(proxied.geom_bodyid[g]).name.startswith(("wam_", "bh_"))
    ]
    scene = [
        g
        for g in range(proxied.ngeom)
        if g not in robot and proxied.geom_bodyid[g] != proxied.body("object").id
    ]
    for g in robot:  # the hand and arm meet the proxy only, exactly as they met the cylinder
        assert not _collide(proxied, g, cyl)
        assert _collide(proxied, g, cap) == _collide(plain, g, plain.geom(OBJECT_GEOM).id)
    for g in scene:  # the cupboard meets the cylinder only
        assert not _collide(proxied, g, cap)
        assert _collide(proxied, g, cyl) == _collide(plain, g, plain.geom(OBJECT_GEOM).id)


def test_the_proxy_is_the_cylinder_on_its_side():
    """A finger capsule near the cylinder's side, at heights within the proxy's straight part:
    MuJoCo's own distance to the proxy equals its distance to the cylinder."""
    m = PhysicsSettings(hand_proxy=True).build(SCENE)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    finger = m.geom("bh_f3_prox_geom").id
    cyl, cap = m.geom(OBJECT_GEOM).id, m.geom(PROXY_GEOM).id
    centre = d.geom_xpos[cyl].copy()
    radius, half = m.geom_size[cyl][:2]
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(40):
        angle, z = (
            rng.uniform(0, 2 * np.pi),
            rng.uniform(-(half - radius) + 0.02, half - radius - 0.02),
        )
        gap = rng.uniform(0.002, 0.02)
        r = radius + m.geom_size[finger][0] + gap
        # a horizontal finger tangent to the side at (angle, z)
        d.geom_xpos[finger] = centre + np.array([r * np.cos(angle), r * np.sin(angle), z])
        tangent = np.array([-np.sin(angle), np.cos(angle), 0.0])
        axis_x = np.cross(tangent, [0.0, 0.0, 1.0])
        rot = np.column_stack([axis_x, np.cross(tangent, axis_x), tangent])
        d.geom_xmat[finger] = rot.ravel()
        to_cyl = mujoco.mj_geomDistance(m, d, finger, cyl, 0.1, None)
        to_cap = mujoco.mj_geomDistance(m, d, finger, cap, 0.1, None)
        assert to_cap == pytest.approx(gap, abs=1e-6)
        assert to_cyl == pytest.approx(to_cap, abs=1e-5)
        checked += 1
    assert checked == 40


@pytest.fixture(scope="module")
def placement(mapper, scene):
    """The scripted pick-and-place to the upper shelf, once, as joint references."""
    motion = pick_and_place_motion(scene, UPPER_SHELF)
    traj = mapper.map(motion.positions[None])
    return traj, motion.hand[None]


def test_ending_at_rest_changes_nothing_before_and_little_after(placement, scene):
    traj, hand = placement
    n = traj.q.shape[1]
    stages = tuple(range(n - 120, n, 30))
    with MujocoExecutor(nthread=1, physics=PhysicsSettings(timestep=1 / 600)) as ex:
        full = ex.execute(traj.q, traj.qd, traj.qdd, hand)
        short = ex.execute(traj.q, traj.qd, traj.qdd, hand, end_at_rest=stages)
        with pytest.raises(InvalidArgumentError, match="end_at_rest"):
            ex.execute(traj.q, traj.qd, traj.qdd, hand, end_at_rest=(n - 10, n - 40))
        with pytest.raises(InvalidArgumentError, match="end_at_rest"):
            ex.execute(traj.q, traj.qd, traj.qdd, hand, end_at_rest=n)
    end = int(short.ended_at[0])
    assert end == stages[0]  # the scripted placement leaves the cylinder standing, at rest
    assert int(full.ended_at[0]) == n
    assert torch.equal(full.qpos[:, :end], short.qpos[:, :end])  # bit for bit before
    assert torch.equal(short.object_pos[0, end:], short.object_pos[0, end].expand(n - end, 3))
    # after: the cylinder the full simulation lets stand on is where it was left
    gap = float((full.object_pos[0, -1] - short.object_pos[0, -1]).norm())
    assert gap < 1e-3
    assert not bool(short.diverged[0])
    assert float(short.object_bottom_z[0, -1]) == pytest.approx(
        scene.shelf_tops[UPPER_SHELF], abs=3e-3
    )


def test_torques_are_reported_against_barretts_limits(executor, mapper, min_jerk):
    """A 1 rad step in J7's reference is flagged; the report is the sensor series' own."""
    from torchdmp.robot.demo import REST_GRASP_POSITION

    start = torch.tensor(REST_GRASP_POSITION, dtype=torch.float64)
    x = torch.cat(
        [
            min_jerk(start, start + torch.tensor([0.0, 0.05, 0.0]), 150),
            start.expand(1, 3) + torch.tensor([0.0, 0.05, 0.0]).expand(60, 3),
        ]
    )[None]
    traj = mapper.map(x)
    hand = torch.tensor((0.0, 0.2, 0.2, 0.2), dtype=torch.float64).expand(1, x.shape[1], 4)
    smooth = executor.execute(traj.q, traj.qd, traj.qdd, hand)
    q = traj.q.clone()
    q[:, 30:, 6] += 1.0
    step = executor.execute(q, traj.qd, traj.qdd, hand)
    limits = torch.tensor(WAM_TORQUE_LIMITS, dtype=torch.float64)
    for res in (smooth, step):  # the report is the applied torque's own maximum and count
        tau = res.arm_torque.abs()
        assert torch.equal(res.peak_torque, tau.amax(dim=1))
        assert torch.equal(res.over_torque_limit, (tau > limits).any(-1).sum(-1))
    assert float(smooth.peak_torque[0, 6]) < WAM_TORQUE_LIMITS[6]
    assert float(step.peak_torque[0, 6]) > WAM_TORQUE_LIMITS[6]
    assert int(step.over_torque_limit[0]) > int(smooth.over_torque_limit[0])


def test_ending_at_rest_keeps_each_rollout_independent_of_its_batch(placement):
    """A roll-out that ends early and one that goes on, in one batch and each alone: the same
    bits (each continues from its own state, with its own zero warm start)."""
    traj, hand = placement
    n = traj.q.shape[1]
    q, qd, qdd, h = (torch.cat([a, a]) for a in (traj.q, traj.qd, traj.qdd, hand))
    h[1, -400:, 1:] = 2.2  # the second hand closes again on the placed cylinder: it goes on
    stages = tuple(range(n - 150, n, 30))
    with MujocoExecutor(nthread=2, physics=PhysicsSettings(timestep=1 / 600)) as ex:
        both = ex.execute(q, qd, qdd, h, end_at_rest=stages)
        alone = [
            ex.execute(
                q[i : i + 1], qd[i : i + 1], qdd[i : i + 1], h[i : i + 1], end_at_rest=stages
            )
            for i in range(2)
        ]
    assert int(both.ended_at[0]) < n and int(both.ended_at[1]) == n
    for i in range(2):
        assert torch.equal(both.qpos[i : i + 1], alone[i].qpos)
        assert torch.equal(both.ended_at[i : i + 1], alone[i].ended_at)
