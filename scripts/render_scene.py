"""Render the cupboard scene (PNG) and a scripted pick-and-place roll-out (GIF), headless.

Usage: python scripts/render_scene.py [--out-dir runs/render] [--shelf 3] [--no-gif]
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # must precede the first MuJoCo import

import argparse
from pathlib import Path

from torchdmp.robot.demo import pick_and_place_motion
from torchdmp.robot.kinematics import TaskSpaceMapper
from torchdmp.robot.render import render_rollout_gif, render_scene_png
from torchdmp.robot.scene import scene_geometry
from torchdmp.robot.simulation import MujocoExecutor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out-dir", type=Path, default=Path("runs/render"))
    parser.add_argument("--shelf", type=int, default=3, help="shelf to place the cylinder on")
    parser.add_argument("--no-gif", action="store_true")
    args = parser.parse_args()

    print(render_scene_png(args.out_dir / "scene_rest.png"))
    motion = pick_and_place_motion(scene_geometry(), args.shelf)
    traj = TaskSpaceMapper().map(motion.positions[None])
    with MujocoExecutor() as executor:
        result = executor.execute(traj.q, traj.qd, traj.qdd, motion.hand[None])
    held = motion.segment_end["hold"]
    print(render_scene_png(args.out_dir / "scene_grasp.png", result.qpos[0, held].numpy()))
    print(
        render_scene_png(
            args.out_dir / "scene_side.png", result.qpos[0, held].numpy(), camera="side"
        )
    )
    if not args.no_gif:
        print(render_rollout_gif(args.out_dir / "pick_and_place.gif", result.qpos[0].numpy()))


if __name__ == "__main__":
    main()
