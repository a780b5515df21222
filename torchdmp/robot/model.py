"""Loading the shipped WAM + BH280 model for MuJoCo and pytorch-kinematics.

One MJCF file (``torchdmp/assets/wam/wam_bh280.xml``) defines the robot; the scene file
includes it, and pytorch-kinematics builds its chain from the same file, so the simulator and
the kinematics can never drift apart.

Frame convention (world = robot base): origin at the centre of the WAM base mounting plate,
z up, the cupboard stands along +y. The hand's fixed task orientation
:data:`HAND_FORWARD_ORIENTATION` points the palm normal (flange z) along +y ("at the
shelves"), tilted down by :data:`HAND_TILT` = 25°, with the finger-opposition axis horizontal
(flange y = world -x): F1 and F2 lie one above the other on the +x side, F3 on the -x side,
so the three fingers close around a vertical cylinder.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from functools import lru_cache

import mujoco
import numpy as np
import pytorch_kinematics as pk
import pytorch_kinematics.mjcf as pk_mjcf
import torch

from torchdmp.assets import model_path

__all__ = [
    "ARM_JOINTS",
    "FLANGE_SITE",
    "GRASP_SITE",
    "HAND_ACTUATORS",
    "HAND_CLOSED",
    "HAND_FORWARD_ORIENTATION",
    "HAND_OPEN",
    "HAND_TILT",
    "REST_POSTURE",
    "WAM_TORQUE_LIMITS",
    "arm_joint_limits",
    "build_arm_chain",
    "hand_orientation",
    "load_robot_model",
    "load_scene_model",
    "pk_joint_type_map_workaround",
    "robot_xml",
]

#: Names of the seven WAM hinges, base to wrist.
ARM_JOINTS: tuple[str, ...] = tuple(f"wam_j{i}" for i in range(1, 8))
#: The four hand commands, in the order of the (K, T, 4) hand-posture arrays:
#: spread (F1 and F2 together, rad) and the proximal flexions of F1, F2, F3 (rad);
#: the distal links follow at one third of their proximal angle.
HAND_ACTUATORS: tuple[str, ...] = ("bh_spread", "bh_f1", "bh_f2", "bh_f3")
#: Site the task-space trajectories refer to: on the palm normal, 0.075 m in front of the
#: palm face, where the axis of the 4 cm-radius cylinder lies in the power grasp (far enough
#: that the tilted palm's rim clears the cylinder).
GRASP_SITE = "grasp_site"
#: DH frame 7 (the flange).
FLANGE_SITE = "wam_flange"

#: Downward tilt of the palm normal from the horizontal (rad, 25 degrees). A level palm
#: drives the wrist (J6, +-1.6 rad) to its limit below shoulder height; tilting it down by 25
#: degrees about the finger-opposition axis makes the lower, centre and upper shelves and the
#: vertical corridor in front of the cupboard reachable inside the joint limits (see
#: assets/README.md, "Workspace").
HAND_TILT: float = 0.4363323129985824


def hand_orientation(tilt: float = HAND_TILT) -> np.ndarray:
    """Fixed task orientation of the grasp site, "pointing at the shelves".

    Columns are the flange axes in world coordinates:
    x = (0, -sin b, -cos b) (F1/F2 pair below the palm centre line), y = (-1, 0, 0)
    (finger opposition axis, horizontal), z = (0, cos b, -sin b) (palm normal toward +y,
    tilted down by b = ``tilt``).

    Returns:
        (3, 3) rotation matrix, float64.
    """
    c, s = float(np.cos(tilt)), float(np.sin(tilt))
    return np.array([[0.0, -1.0, 0.0], [-s, 0.0, c], [-c, 0.0, -s]])


#: :func:`hand_orientation` at :data:`HAND_TILT`, as nested tuples.
HAND_FORWARD_ORIENTATION: tuple[tuple[float, ...], ...] = tuple(
    tuple(float(v) for v in row) for row in hand_orientation()
)

#: Rest posture (rad): arm turned toward the cupboard (J1 = pi/2), elbow bent, J3 = J5 = J7 =
#: 0, hand in HAND_FORWARD_ORIENTATION; the grasp site is then at (0, 0.55, 0.60) m, in front
#: of the cupboard (front edge y = 0.76) above the centre shelf. Solved once by IK.
REST_POSTURE: tuple[float, ...] = (1.5708, 0.1481, 0.0, 2.2661, 0.0, -0.4071, 0.0)

#: Barrett's published joint torque limits of the 7-DOF WAM (N m), joints 1 to 7
#: (assets/README.md). The model reports torques against them; it does not enforce them.
WAM_TORQUE_LIMITS: tuple[float, ...] = (25.0, 20.0, 15.0, 15.0, 5.0, 5.0, 5.0)

#: Hand posture commands (spread, F1, F2, F3 proximal flexion; rad): open for the approach,
#: closed for the power grasp of the cylinder (the fingers stop on the object; the position
#: servo keeps squeezing toward the command).
HAND_OPEN: tuple[float, ...] = (0.0, 0.2, 0.2, 0.2)
HAND_CLOSED: tuple[float, ...] = (0.0, 2.2, 2.2, 2.2)


def robot_xml() -> str:
    """The robot MJCF (arm + hand, no scene) as a string."""
    return model_path("wam").read_text()


@lru_cache(maxsize=1)
def _cached_scene_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(model_path("scene")))


def load_scene_model() -> mujoco.MjModel:
    """A fresh MuJoCo model of the cupboard scene (robot + cupboard + cylinder)."""
    return mujoco.MjModel.from_xml_path(str(model_path("scene")))


def load_robot_model() -> mujoco.MjModel:
    """A fresh MuJoCo model of the robot alone (the file pytorch-kinematics reads)."""
    return mujoco.MjModel.from_xml_path(str(model_path("wam")))


def arm_joint_limits(model: mujoco.MjModel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper limits (rad) of the seven arm joints, read from the MJCF.

    Returns:
        ``(lower, upper)``, each of shape (7,).
    """
    m = _cached_scene_model() if model is None else model
    ranges = np.array([m.joint(name).range for name in ARM_JOINTS])  # (7, 2)
    return ranges[:, 0].copy(), ranges[:, 1].copy()


@contextlib.contextmanager
def pk_joint_type_map_workaround() -> Iterator[None]:
    """Work around pytorch-kinematics' MJCF joint-type lookup (0.10.0 with MuJoCo >= 3).

    ``pytorch_kinematics.mjcf.JOINT_TYPE_MAP`` is keyed by ``mujoco.mjtJoint`` members, while
    the loader looks it up with ``joint.type[0]``, a ``numpy.int32``; the lookup raises
    ``KeyError: np.int32(3)``. Inside this context the map is replaced by one keyed by plain
    ``int`` (which hash and compare equal to numpy integers); the original is restored on exit.
    This is the project's only work-around for the bug; ``tests/robot/test_model.py`` fails
    once upstream no longer needs it.
    """
    original = pk_mjcf.JOINT_TYPE_MAP
    patched = {int(key): value for key, value in original.items()}
    pk_mjcf.JOINT_TYPE_MAP = patched
    try:
        yield
    finally:
        pk_mjcf.JOINT_TYPE_MAP = original


def build_arm_chain(
    end_frame: str = GRASP_SITE,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str = "cpu",
) -> pk.SerialChain:
    """Serial pytorch-kinematics chain from the WAM base to ``end_frame``.

    Built from the same MJCF MuJoCo simulates (rooted at body ``wam_base``, whose pose in the
    world is the identity), so its joints are exactly :data:`ARM_JOINTS`.

    Args:
        end_frame: a body or site name below the base, e.g. ``"grasp_site"`` or
            ``"wam_flange"``.
        dtype: floating dtype of the chain (float64 for sub-micrometre agreement).
        device: torch device of the chain.

    Returns:
        A ``pytorch_kinematics.SerialChain`` with 7 joints.
    """
    with pk_joint_type_map_workaround():
        chain = pk.build_chain_from_mjcf(robot_xml(), body="wam_base")
    serial = pk.SerialChain(chain, end_frame)
    serial = serial.to(dtype=dtype, device=device)
    names = tuple(serial.get_joint_parameter_names())
    if names != ARM_JOINTS:  # pragma: no cover - guards against model edits
        raise RuntimeError(f"build_arm_chain: expected joints {ARM_JOINTS}, chain has {names}")
    return serial
