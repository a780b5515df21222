"""Gymnasium environments for torchdmp's tasks (needs the ``gym`` extra).

Importing this package registers

- ``torchdmp/ViaPoint-v0``: the via-point task (:class:`~torchdmp.envs.viapoint.ViaPointEnv`);
- ``torchdmp/PickAndPlace-v0``: pick-and-place in MuJoCo
  (:class:`~torchdmp.envs.pick_and_place.PickAndPlaceEnv`), up or down with
  ``gymnasium.make("torchdmp/PickAndPlace-v0", direction="down")``.

Both are episodic black-box environments: the action is the flat vector of the parameters
the task's PI² learns (θ and goals, see :class:`~torchdmp.layout.ParameterLayout`), one
``step`` runs the whole DMP sequence and ends the episode, and the reward is minus the
task's own cost. Each also has a vector form that runs a batch of actions as one batch of
roll-outs: ``gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")``.

The core package does not import gymnasium; only this subpackage does.
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError as err:  # pragma: no cover - exercised in a subprocess by the tests
    raise ImportError(
        "torchdmp.envs needs gymnasium, which is not installed: pip install torchdmp[gym]"
    ) from err

from torchdmp.envs._base import EpisodicMPEnv, EpisodicMPVectorEnv
from torchdmp.envs.pick_and_place import PickAndPlaceEnv, PickAndPlaceVectorEnv
from torchdmp.envs.viapoint import ViaPointEnv, ViaPointVectorEnv

#: the registered ids, with their single and vector entry points
ENV_IDS = {
    "torchdmp/ViaPoint-v0": (
        "torchdmp.envs.viapoint:ViaPointEnv",
        "torchdmp.envs.viapoint:ViaPointVectorEnv",
    ),
    "torchdmp/PickAndPlace-v0": (
        "torchdmp.envs.pick_and_place:PickAndPlaceEnv",
        "torchdmp.envs.pick_and_place:PickAndPlaceVectorEnv",
    ),
}


def _register() -> None:
    for env_id, (entry, vector_entry) in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(id=env_id, entry_point=entry, vector_entry_point=vector_entry)


_register()

__all__ = [
    "ENV_IDS",
    "EpisodicMPEnv",
    "EpisodicMPVectorEnv",
    "PickAndPlaceEnv",
    "PickAndPlaceVectorEnv",
    "ViaPointEnv",
    "ViaPointVectorEnv",
]
