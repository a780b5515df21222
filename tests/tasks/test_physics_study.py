"""The faithfulness study: its comparison by hand, and the chosen physics against the
1/2400 s reference on a fixed policy set (the initial policies and one exploration batch per
direction)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchdmp.robot.physics import PhysicsSettings
from torchdmp.tasks.physics_study import (
    SimulatedBatch,
    compare,
    learned_policies,
    policy_batches,
    simulate,
)
from torchdmp.tasks.pick_and_place import PickAndPlaceConfig


def _batch(held, placed, standing, pos, axis_z, total) -> SimulatedBatch:
    k = len(held)
    costs = {name: np.zeros(k) for name in ("grasp", "avoidance", "acceleration", "release_height")}
    costs["total"] = np.asarray(total, dtype=float)
    return SimulatedBatch(
        outcomes={
            "held": np.asarray(held),
            "placed": np.asarray(placed),
            "standing": np.asarray(standing),
        },
        final_pos=np.asarray(pos, dtype=float),
        final_axis_z=np.asarray(axis_z, dtype=float),
        costs=costs,
        peak_torque=np.zeros((k, 7)),
        over_torque_limit=np.zeros(k, dtype=int),
        diverged=np.zeros(k, dtype=bool),
        ended_at=np.zeros(k, dtype=int),
        ended_early=np.zeros(k, dtype=bool),
    )


def test_compare_counts_flips_and_pose_differences_by_hand():
    ref = _batch(
        [True, True, False],
        [True, True, True],
        [True, False, True],
        [[0, 0, 0], [1, 0, 0], [0, 0, 1]],
        [1.0, 1.0, 0.0],
        [0.3, 0.4, 1.0],
    )
    cand = _batch(
        [True, False, False],
        [True, True, True],
        [True, False, False],
        [[0, 0, 0.003], [1, 0, 0], [0, 0, 0]],
        [np.cos(np.radians(2.0)), 1.0, 1.0],
        [0.31, 0.4, 0.5],
    )
    out = compare([ref], [cand])
    assert out["rollouts"] == 3
    assert (out["held_flips"], out["placed_flips"], out["standing_flips"]) == (1, 0, 1)
    assert out["flips"] == 2 and out["rollouts_flipped"] == 2
    assert out["held_agreement_pct"] == pytest.approx(200 / 3)
    # the pose is compared only where no outcome flipped: roll-out 0
    assert out["final_position_diff_m"]["max"] == pytest.approx(0.003)
    assert out["final_tilt_diff_deg"]["max"] == pytest.approx(2.0)
    assert out["cost_total_diff"]["max"] == pytest.approx(0.5)
    assert out["cost_total_diff"]["mean"] == pytest.approx((0.01 + 0.0 + 0.5) / 3)


def test_learned_policies_skip_unfinished_sessions(tmp_path):
    state = {"x": torch.zeros(1)}
    for name, history in (("up-hierarchical_seed0", 3), ("down-shape_seed1", 2)):
        folder = tmp_path / name
        folder.mkdir()
        ckpt = {
            "settings": {"task": {"direction": name.split("-")[0]}},
            "spec": {"n_updates": 2},
            "sequence": state,
            "history": [{"total": 1.0}] * history,
        }
        torch.save(ckpt, folder / "checkpoint.pt")
    found = learned_policies(tmp_path)
    assert [(n, d) for n, d, _ in found] == [("up-hierarchical_seed0", "up")]


@pytest.fixture(scope="module")
def policy_set():
    config = PickAndPlaceConfig()
    return config, policy_batches(config, noisy_seeds=1, n_rollouts=5)


def test_the_chosen_physics_agrees_with_the_reference(policy_set):
    """On the fixed set: ending at rest gives the very outcomes and costs of the full
    simulation, and the chosen physics agrees with the 1/2400 s reference on at least
    90 % of the roll-outs for each outcome (the study: 97 % and more over 277 roll-outs; the
    contact dynamics is chaotic, so some flip under any change, even of a micrometre)."""
    config, batches = policy_set
    assert sum(b.q.shape[0] for b in batches) == 12
    assert config.physics == PhysicsSettings() and config.end_at_rest  # the task's choice
    full, _, _ = simulate(batches, config.physics, config, end_at_rest=False)
    chosen, _, _ = simulate(batches, config.physics, config, end_at_rest=True)
    assert sum(int(r.ended_early.sum()) for r in chosen) > 0
    same = compare(full, chosen)
    assert same["flips"] == 0, same
    assert same["final_position_diff_m"]["max"] < 1e-3
    assert same["cost_total_diff"]["max"] == 0.0  # the same costs, bit for bit
    reference, _, _ = simulate(batches, PhysicsSettings(timestep=1 / 2400), config)
    out = compare(reference, chosen)
    for name in ("held", "placed", "standing"):
        assert out[f"{name}_agreement_pct"] >= 90.0, out
    assert out["final_position_diff_m"]["median"] < 0.01


def test_gravity_load_is_minus_what_inverse_dynamics_applies():
    """Σ_b of the per-body split equals MuJoCo's recursive Newton–Euler (mj_inverse at rest,
    contacts off) with the opposite sign, at several postures and joints."""
    import mujoco

    from torchdmp.assets import model_path
    from torchdmp.robot.model import ARM_JOINTS, REST_POSTURE
    from torchdmp.tasks.physics_study import gravity_load

    m = PhysicsSettings().build(str(model_path("scene")))
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(1)
    for q in [
        np.array(REST_POSTURE),
        *(np.array(REST_POSTURE) + rng.normal(0, 0.3, 7) for _ in range(3)),
    ]:
        mujoco.mj_resetData(m, d)
        d.qpos[[m.joint(j).qposadr[0] for j in ARM_JOINTS]] = q
        mujoco.mj_inverse(m, d)
        for joint in ("wam_j2", "wam_j4"):
            load = gravity_load(q, joint)
            total = sum(v for k, v in load.items() if k != "object")
            applied = d.qfrc_inverse[m.joint(joint).dofadr[0]]
            assert total == pytest.approx(-applied, abs=1e-9)


def test_more_flips_p_is_the_exact_sign_test():
    from torchdmp.tasks.physics_study import more_flips_p

    candidate = np.array([1, 1, 1, 0, 1], dtype=bool)
    baseline = np.array([0, 0, 0, 1, 1], dtype=bool)  # the shared flip does not count
    assert more_flips_p(candidate, baseline) == pytest.approx((4 + 1) / 16)
    assert more_flips_p(baseline, candidate) == pytest.approx(15 / 16)
    assert more_flips_p(candidate, candidate) == 1.0
