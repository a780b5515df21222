"""Robot and scene models shipped with torchdmp (package data, no network needed).

The models are plain MJCF files installed with the package:

* ``"wam"``   -> ``wam/wam_bh280.xml``: Barrett WAM 7-DOF arm + BH280 hand (robot only;
  pytorch-kinematics builds its chain from this file),
* ``"scene"`` -> ``scene/cupboard_scene.xml``: the robot (included from the file above, no
  second copy) in front of a four-shelf cupboard with the 30 cm cylinder.

Figures and their sources are listed in ``README.md`` beside this file.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["MODEL_FILES", "model_path"]

#: Short model names and their files, relative to this package.
MODEL_FILES: dict[str, str] = {
    "wam": "wam/wam_bh280.xml",
    "scene": "scene/cupboard_scene.xml",
}


def model_path(name: str) -> Path:
    """Return the filesystem path of a shipped model file.

    Args:
        name: one of the keys of :data:`MODEL_FILES` (``"wam"`` or ``"scene"``).

    Returns:
        Absolute path of the MJCF file inside the installed package.

    Raises:
        ValueError: ``name`` is not a known model name.
    """
    try:
        relative = MODEL_FILES[name]
    except KeyError:
        raise ValueError(
            f"model_path: name must be one of {sorted(MODEL_FILES)}, got {name!r}"
        ) from None
    path = Path(str(resources.files(__name__).joinpath(relative)))
    if not path.is_file():
        raise FileNotFoundError(f"model_path: packaged model file missing: {path}")
    return path
