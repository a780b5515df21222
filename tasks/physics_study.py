"""Faithfulness of cheaper physics for pick-and-place: the same policies, simulated twice.

A fixed set of policies is mapped to joint space once; every physics setting
(:class:`~torchdmp.robot.physics.PhysicsSettings`) then simulates exactly the same joint
references, and each roll-out's outcomes are compared with a reference simulation:

* **held**: the object is in the hand when the release starts (Eq. 25's G is 0 there);
* **placed**: it ends on the target shelf (the cost's "arrived": standing or toppled);
* **standing**: it ends upright (tilt < 15°) on the target shelf (the tables' "placed");
* the object's final pose (position in m, tilt in degrees), and each cost component of
  Eq. 25 summed over the roll-out.

The policy set: the initial policy of each direction; the learned policies of a reproduction
run (the final parameters of every session checkpoint found under a folder); and, per
direction and seed, one PI² exploration batch (K roll-outs at update 0's exploration, the
widest) around the initial policy.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from torchdmp import PI2
from torchdmp.robot.physics import PhysicsSettings
from torchdmp.tasks.pick_and_place import (
    PickAndPlace,
    PickAndPlaceConfig,
    make_sequence,
    object_in_gripper,
    object_on_shelf,
    object_standing,
    pi2_groups,
)

__all__ = [
    "OUTCOMES",
    "PolicyBatch",
    "SimulatedBatch",
    "compare",
    "contact_heights",
    "flipped",
    "learned_policies",
    "more_flips_p",
    "policy_batches",
    "simulate",
]

OUTCOMES = ("held", "placed", "standing")
COST_COMPONENTS = ("grasp", "avoidance", "acceleration", "release_height", "total")


@dataclass
class PolicyBatch:
    """Roll-outs of one direction, mapped to joint space (the simulation's whole input)."""

    label: str  # "initial", "learned", "noisy"
    direction: str
    rollout: object  # SequenceRollout
    avoid: torch.Tensor  # (K, T₂, 3)
    q: torch.Tensor  # (K, T, 7)
    qd: torch.Tensor
    qdd: torch.Tensor
    hand: torch.Tensor  # (K, T, 4)
    tracked: torch.Tensor  # (K,)
    names: list[str] = field(default_factory=list)


@dataclass
class SimulatedBatch:
    """One batch simulated with one physics setting."""

    outcomes: dict[str, np.ndarray]  # name -> (K,) bool
    final_pos: np.ndarray  # (K, 3)
    final_axis_z: np.ndarray  # (K,) z component of the cylinder's axis at the end
    costs: dict[str, np.ndarray]  # component -> (K,)
    peak_torque: np.ndarray  # (K, 7)
    over_torque_limit: np.ndarray  # (K,)
    diverged: np.ndarray  # (K,)
    ended_at: np.ndarray  # (K,)
    ended_early: np.ndarray  # (K,) ended at rest before the last sample


def _worlds(config: PickAndPlaceConfig) -> dict[str, PickAndPlace]:
    return {d: PickAndPlace(config.replace(direction=d), nthread=1) for d in ("up", "down")}


def _batch(world: PickAndPlace, sequence, label: str, names: list[str]) -> PolicyBatch:
    out, avoid = world.rollout(sequence)
    path = out.positions
    joints = world.mapper.map(path[..., :3])
    tracked = joints.position_error.amax(dim=-1) <= world.mapper.tolerance
    return PolicyBatch(
        label,
        world.config.direction,
        out,
        avoid,
        joints.q,
        joints.qd,
        joints.qdd,
        world._hand(path[..., 3:]),
        tracked,
        names,
    )


def learned_policies(folder: Path) -> list[tuple[str, str, dict]]:
    """(name, direction, sequence state) of every finished session checkpoint under
    ``folder`` (one whose learning curve has all its updates)."""
    from torchdmp.checkpoint import torch_load

    found = []
    for path in sorted(Path(folder).glob("**/checkpoint.pt")):
        ckpt = torch_load(path)
        task = ckpt.get("settings", {}).get("task", {})
        n_updates = ckpt.get("spec", {}).get("n_updates")
        if not isinstance(n_updates, int) or len(ckpt.get("history", [])) != n_updates + 1:
            continue  # unfinished
        found.append((path.parent.name, str(task["direction"]), ckpt["sequence"]))
    return found


def policy_batches(
    config: PickAndPlaceConfig,
    *,
    learned: Path | None = None,
    noisy_seeds: int = 25,
    n_rollouts: int = 5,
) -> list[PolicyBatch]:
    """The fixed policy set (see the module docstring), as batches per direction and kind."""
    worlds = _worlds(config)
    batches = []
    for direction, world in worlds.items():
        seq = make_sequence(world.config, world.geometry)
        batches.append(_batch(world, seq, "initial", [f"initial-{direction}"]))
    if learned is not None:
        for name, direction, state in learned_policies(learned):
            world = worlds[direction]
            seq = make_sequence(world.config, world.geometry)
            seq.load_state_dict(state)
            batches.append(_batch(world, seq, "learned", [name]))
    for direction, world in worlds.items():
        for seed in range(noisy_seeds):
            seq = make_sequence(world.config, world.geometry)
            opt = PI2(pi2_groups(seq, world.config), n_rollouts=n_rollouts, seed=seed)
            with opt.explore():
                batch = _batch(
                    world,
                    seq,
                    "noisy",
                    [f"noisy-{direction}-s{seed}-k{k}" for k in range(n_rollouts)],
                )
            batches.append(batch)
    return batches


def simulate(
    batches: list[PolicyBatch],
    physics: PhysicsSettings,
    config: PickAndPlaceConfig,
    nthread: int | None = None,
    end_at_rest: bool = False,
    object_shift: float = 0.0,
) -> tuple[list[SimulatedBatch], float, float]:
    """Simulate every batch with ``physics`` (ending roll-outs whose placed object rests, if
    ``end_at_rest``: see :meth:`~torchdmp.tasks.pick_and_place.PickAndPlace.rest_samples`);
    ``object_shift``: move the cylinder's start by this much along x (m; a perturbation that
    measures the chaos). Returns the results, MuJoCo's CPU seconds (its threads included) and
    wall seconds of the executions alone."""
    from torchdmp.robot import MujocoExecutor

    worlds = _worlds(config)
    results = []
    cpu = wall = 0.0
    with MujocoExecutor(control_dt=config.dt, nthread=nthread, physics=physics) as executor:
        for b in batches:
            world = worlds[b.direction]
            c0, w0 = time.process_time(), time.perf_counter()
            n1, n = b.rollout[0].n_samples, b.q.shape[1]
            rest = world.rest_samples(n1, n) if end_at_rest else ()
            start = None
            if object_shift:
                start = executor.object_rest.copy()
                start[0] += object_shift
            ex = executor.execute(
                b.q, b.qd, b.qdd, b.hand, end_at_rest=rest or None, object_qpos=start
            )
            cpu += time.process_time() - c0
            wall += time.perf_counter() - w0
            executable = b.tracked & ~ex.diverged
            costs = world.costs(b.rollout, b.avoid, ex, executable)
            totals = {k: v.sum(-1) if v.dim() == 2 else v for k, v in costs.totals().items()}
            n1 = b.rollout[0].n_samples
            release = config.release_index
            held = object_in_gripper(ex, n1, release)[:, -1]
            top = world.geometry.target_top
            quat = ex.object_quat[:, -1]
            axis_z = 1.0 - 2.0 * (quat[:, 1] * quat[:, 1] + quat[:, 2] * quat[:, 2])
            results.append(
                SimulatedBatch(
                    outcomes={
                        "held": (held & executable).numpy(),
                        "placed": (object_on_shelf(ex, top) & executable).numpy(),
                        "standing": (object_standing(ex, top) & executable).numpy(),
                    },
                    final_pos=ex.object_pos[:, -1].numpy(),
                    final_axis_z=axis_z.numpy(),
                    costs={k: totals[k].numpy() for k in COST_COMPONENTS},
                    peak_torque=ex.peak_torque.numpy(),
                    over_torque_limit=ex.over_torque_limit.numpy(),
                    diverged=ex.diverged.numpy(),
                    ended_at=ex.ended_at.numpy(),
                    ended_early=(ex.ended_at < b.q.shape[1]).numpy(),
                )
            )
    return results, cpu, wall


def _cat(results: list[SimulatedBatch], get) -> np.ndarray:
    return np.concatenate([get(r) for r in results])


def compare(reference: list[SimulatedBatch], candidate: list[SimulatedBatch]) -> dict:
    """Agreement of ``candidate`` with ``reference`` over all roll-outs (see module)."""
    out: dict = {"rollouts": int(sum(len(r.diverged) for r in reference))}
    flips = 0
    any_flip = np.zeros(out["rollouts"], dtype=bool)
    for name in OUTCOMES:
        a = _cat(reference, lambda r, n=name: r.outcomes[n])
        b = _cat(candidate, lambda r, n=name: r.outcomes[n])
        differ = a != b
        any_flip |= differ
        flips += int(differ.sum())
        out[f"{name}_agreement_pct"] = 100.0 * float(np.mean(~differ))
        out[f"{name}_flips"] = int(differ.sum())
        out[f"{name}_count"] = int(b.sum())
    out["flips"] = flips
    out["rollouts_flipped"] = int(any_flip.sum())
    dpos = np.linalg.norm(
        _cat(reference, lambda r: r.final_pos) - _cat(candidate, lambda r: r.final_pos), axis=-1
    )
    tilt = lambda r: np.degrees(np.arccos(np.clip(r.final_axis_z, -1.0, 1.0)))  # noqa: E731
    dtilt = np.abs(_cat(reference, tilt) - _cat(candidate, tilt))
    # the final pose of roll-outs whose outcomes agree (a flip moves the object anywhere)
    same = ~any_flip
    out["final_position_diff_m"] = _stats(dpos[same])
    out["final_tilt_diff_deg"] = _stats(dtilt[same])
    for name in COST_COMPONENTS:
        d = np.abs(
            _cat(reference, lambda r, n=name: r.costs[n])
            - _cat(candidate, lambda r, n=name: r.costs[n])
        )
        out[f"cost_{name}_diff"] = _stats(d)
    return out


def flipped(reference: list[SimulatedBatch], candidate: list[SimulatedBatch]) -> np.ndarray:
    """(N,) roll-outs with some outcome (held, placed, standing) unlike the reference's."""
    out = np.zeros(sum(len(r.diverged) for r in reference), dtype=bool)
    for name in OUTCOMES:
        out |= _cat(reference, lambda r, n=name: r.outcomes[n]) != _cat(
            candidate, lambda r, n=name: r.outcomes[n]
        )
    return out


def more_flips_p(candidate: np.ndarray, baseline: np.ndarray) -> float:
    """One-sided exact sign test (McNemar's, paired by roll-out) that ``candidate`` flips
    more roll-outs than ``baseline`` does: P(X ≥ b) for X ~ Binomial(b + c, 1/2), with b the
    roll-outs only the candidate flips and c those only the baseline flips."""
    b = int((candidate & ~baseline).sum())
    c = int((baseline & ~candidate).sum())
    n = b + c
    if n == 0:
        return 1.0
    return float(sum(math.comb(n, i) for i in range(b, n + 1)) / 2.0**n)


def _stats(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {"mean": math.nan, "median": math.nan, "max": math.nan}
    return {
        "mean": float(values.mean()),
        "median": float(np.median(values)),
        "max": float(values.max()),
    }


def contact_heights(
    batches: list[PolicyBatch], physics: PhysicsSettings, config: PickAndPlaceConfig
) -> tuple[np.ndarray, dict[str, float]]:
    """Heights (m, from the cylinder's centre along its axis) of every hand–cylinder contact
    of ``batches``, one physics step at a time (slow: a Python loop; for a few policies),
    and MuJoCo's own timers over those steps (µs per step, one thread: ``step``,
    ``collision``, ``narrow_phase``, ``constraint`` (the solver, noslip included), ...)."""
    import mujoco

    from torchdmp.robot import MujocoExecutor

    heights = []
    timer = mujoco.mjtTimer
    names = {
        "step": timer.mjTIMER_STEP,
        "collision": timer.mjTIMER_POS_COLLISION,
        "broad_phase": timer.mjTIMER_COL_BROAD,
        "narrow_phase": timer.mjTIMER_COL_NARROW,
        "constraint": timer.mjTIMER_CONSTRAINT,
        "kinematics": timer.mjTIMER_POS_KINEMATICS,
        "make_constraints": timer.mjTIMER_POS_MAKE,
        "project_constraints": timer.mjTIMER_POS_PROJECT,
    }
    totals = dict.fromkeys(names, 0.0)
    steps = 0
    with MujocoExecutor(control_dt=config.dt, nthread=1, physics=physics) as executor:
        m = executor.model
        d = mujoco.MjData(m)
        obj_body = m.body("object").id
        hand = {g for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name.startswith("bh_")}
        obj_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] == obj_body}
        s = executor.substeps
        for b in batches:
            ctrl = np.repeat(
                executor._controls(b.q.numpy(), b.qd.numpy(), b.qdd.numpy(), b.hand.numpy()),
                s,
                axis=1,
            )
            init = executor.initial_states(b.q[:, 0].numpy(), b.hand[:, 0].numpy())
            for i in range(ctrl.shape[0]):
                mujoco.mj_resetData(m, d)
                mujoco.mj_setState(m, d, init[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
                for t in range(ctrl.shape[1]):
                    d.ctrl[:] = ctrl[i, t]
                    mujoco.mj_step(m, d)
                    if d.ncon == 0:
                        continue
                    geom = d.contact.geom  # (ncon, 2)
                    pairs = [
                        j
                        for j, (g1, g2) in enumerate(geom)
                        if (g1 in hand and g2 in obj_geoms) or (g2 in hand and g1 in obj_geoms)
                    ]
                    if not pairs:
                        continue
                    rot = d.xmat[obj_body].reshape(3, 3)
                    rel = d.contact.pos[pairs] - d.xpos[obj_body]  # (n, 3)
                    heights.append(rel @ rot[:, 2])
                for key, t in names.items():  # the timers restart with mj_resetData
                    totals[key] += d.timer[int(t)].duration
                steps += ctrl.shape[1]
    per_step = {key: 1e6 * v / max(steps, 1) for key, v in totals.items()}
    return (np.concatenate(heights) if heights else np.zeros(0)), per_step


def gravity_load(q: np.ndarray, joint: str = "wam_j2") -> dict[str, float]:
    """Static gravity torque (N m) about ``joint`` of the arm at joint positions q (7,), split
    by body: Σ_b ((c_b − p) × m_b g) · a over the bodies beyond the joint (c_b the body's
    centre of mass, p and a the joint's anchor and axis); the hand's bodies are summed as
    ``"hand"``. With ``"object"``: the same for the 0.25 kg cylinder held at the grasp site."""
    import mujoco

    from torchdmp.assets import model_path
    from torchdmp.robot.model import ARM_JOINTS, GRASP_SITE

    m = PhysicsSettings().build(str(model_path("scene")))
    d = mujoco.MjData(m)
    d.qpos[[m.joint(j).qposadr[0] for j in ARM_JOINTS]] = np.asarray(q, dtype=float)
    mujoco.mj_forward(m, d)
    jid = m.joint(joint).id
    anchor, axis = d.xanchor[jid], d.xaxis[jid]
    gravity = m.opt.gravity
    first = m.jnt_bodyid[jid]
    out: dict[str, float] = {}
    for b in range(m.nbody):
        # bodies in the joint's subtree (the joint's own body and its descendants)
        a = b
        while a not in (0, first):
            a = m.body_parentid[a]
        if a != first or m.body(b).name == "object":
            continue
        name = m.body(b).name
        key = "hand" if name.startswith("bh_") else name
        tau = float(np.dot(np.cross(d.xipos[b] - anchor, m.body_mass[b] * gravity), axis))
        out[key] = out.get(key, 0.0) + tau
    site = d.site_xpos[m.site(GRASP_SITE).id]
    mass = float(m.body_mass[m.body("object").id])
    out["object"] = float(np.dot(np.cross(site - anchor, mass * gravity), axis))
    return out
