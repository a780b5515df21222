"""Reproduce the pick-and-place experiments (section V, Figs. 10–12). Same as
``torchdmp-pick-and-place``.

    python scripts/reproduce_pick_and_place.py --out runs/pick_and_place

(MuJoCo renders with EGL unless MUJOCO_GL says otherwise; main() sets that default too.)
"""

import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

from torchdmp.tasks.reproduce_pick_and_place import main

if __name__ == "__main__":
    sys.exit(main())
