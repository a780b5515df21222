"""Physics settings of the simulated cupboard scene, chosen by a faithfulness study.

MuJoCo integrates the scene with the semi-implicit ``implicitfast`` integrator, the Newton
solver on elliptic friction cones (``impratio`` 10: stiff tangential contacts, the fingers do
not let the held cylinder slip), optional noslip iterations and multi-contact convex
collision (``multiccd``). What a pick-and-place roll-out costs depends on three of these:

* ``timestep`` h: every physics step costs about the same, so the cost is ∝ 1/h; the
  control period (1/300 s) must be a whole multiple of h;
* ``noslip_iterations``: a post-processing pass that removes the residual slip of the soft
  contacts;
* ``sleep``: MuJoCo's island sleeping;
* ``hand_proxy``: the hand meets the cylinder through a coaxial capsule of the cylinder's
  radius whose straight side spans the cylinder's side up to one radius from each end (the
  cylinder itself then touches only the cupboard). Capsule–capsule and capsule–box pairs have
  closed-form colliders; cylinder pairs go through the general convex collider at every
  step. A contact on the side at height |z| ≤ h_c − r from the cylinder's centre (h_c its
  half height, r its radius) is the same on both shapes, so the proxy is exact as long as the
  hand touches the side there (the study logs the contact heights to check this).

``scripts/physics_study.py`` simulates a fixed set of policies (initial, learned, noisy) with
each candidate and with a 1/2400 s reference, and keeps a setting only if it flips no more
outcomes (held, placed, standing) against the reference than 1/1200 s does; its table is in
``docs/physics.md``. The defaults here are that choice; the scene file's ``<option>`` holds the
same values.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import mujoco

from torchdmp.exceptions import InvalidArgumentError

if TYPE_CHECKING:
    from torchdmp.robot.scene import SceneLayout

__all__ = ["PhysicsSettings"]

#: geoms of the cylinder and of its hand proxy
OBJECT_GEOM, PROXY_GEOM = "object_geom", "object_hand_proxy"
#: collision bits (see the scene file): scene 1, robot 2, object 4
_SCENE_BIT, _ROBOT_BIT = 1, 2


@dataclass(frozen=True)
class PhysicsSettings:
    """MuJoCo settings of the cupboard scene (see the module docstring).

    Attributes:
        timestep: physics step h (s); 1/300 s must be a whole multiple of it.
        noslip_iterations: MuJoCo's noslip post-processing iterations (0: off).
        hand_proxy: let the hand touch a capsule inside the cylinder instead of the cylinder.
        sleep: MuJoCo's island sleeping (bodies at rest stop being integrated).
    """

    timestep: float = 1.0 / 1200.0
    noslip_iterations: int = 2
    hand_proxy: bool = False
    sleep: bool = False

    def __post_init__(self) -> None:
        h = self.timestep
        if isinstance(h, bool) or not isinstance(h, int | float) or not math.isfinite(h) or h <= 0:
            raise InvalidArgumentError(f"timestep must be a finite number > 0 (s), got {h!r}")
        n = self.noslip_iterations
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise InvalidArgumentError(f"noslip_iterations must be an integer >= 0, got {n!r}")
        for name in ("hand_proxy", "sleep"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidArgumentError(
                    f"{name} must be True or False, got {getattr(self, name)!r}"
                )

    def substeps(self, control_dt: float) -> int:
        """Physics steps per control period; raises if ``control_dt`` is not a multiple of h."""
        ratio = control_dt / self.timestep
        n = round(ratio)
        if n < 1 or abs(ratio - n) > 1e-6:
            raise InvalidArgumentError(
                f"control_dt must be a positive multiple of the physics timestep "
                f"{self.timestep}, got {control_dt}"
            )
        return n

    def label(self) -> str:
        """A short name, e.g. ``"1/600 s, noslip 2, proxy"``."""
        parts = [f"1/{round(1.0 / self.timestep)} s", f"noslip {self.noslip_iterations}"]
        if self.hand_proxy:
            parts.append("proxy")
        if self.sleep:
            parts.append("sleep")
        return ", ".join(parts)

    def to_dict(self) -> dict:
        return asdict(self)

    def build(
        self, scene_file: str | None = None, layout: SceneLayout | None = None
    ) -> mujoco.MjModel:
        """Compile the scene file (default: the shipped one) with these settings, its shelves
        placed by ``layout`` (default: as in the file)."""
        if scene_file is None:
            from torchdmp.assets import model_path

            scene_file = str(model_path("scene"))
        spec = mujoco.MjSpec.from_file(scene_file)
        if layout is not None and not layout.is_default:
            layout.apply(spec)
        spec.option.timestep = float(self.timestep)
        spec.option.noslip_iterations = int(self.noslip_iterations)
        if self.sleep:
            spec.option.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
        if self.hand_proxy:
            _add_hand_proxy(spec)
        return spec.compile()


def _add_hand_proxy(spec: mujoco.MjSpec) -> None:
    """Give the object a massless capsule that alone collides with the robot (see module)."""
    cylinder = spec.geom(OBJECT_GEOM)
    radius, half = float(cylinder.size[0]), float(cylinder.size[1])
    if half <= radius:  # pragma: no cover - guards against scene edits
        raise InvalidArgumentError("the hand proxy needs a cylinder taller than its diameter")
    body = spec.body("object")
    proxy = body.add_geom()
    proxy.name = PROXY_GEOM
    proxy.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    proxy.size = [radius, half - radius, 0.0]
    proxy.pos = list(cylinder.pos)
    proxy.quat = list(cylinder.quat)
    proxy.mass = 0.0  # the cylinder keeps the object's mass and inertia
    proxy.contype, proxy.conaffinity = 0, _ROBOT_BIT  # touched by the robot only
    proxy.condim = cylinder.condim
    proxy.friction = list(cylinder.friction)
    proxy.group = 4  # not drawn
    proxy.rgba = [0.0, 0.0, 0.0, 0.0]
    cylinder.contype, cylinder.conaffinity = 0, _SCENE_BIT  # touches the cupboard only
