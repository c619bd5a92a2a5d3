"""The export stage: hands the chain's data to the format writers in skinning.exchange."""

from __future__ import annotations

import os

import click

from cli.pipeline import Pipeline


def export(state: Pipeline, fmt: str, path: str) -> None:
    """Write ``state`` as ``fmt`` to ``path`` and print a one-line summary on stderr."""
    from skinning.exchange import WRITERS
    from skinning.exchange.npz import skeleton_arrays
    from skinning.kinematics import bind_pose, motion_world

    state.require_motion(f"export {fmt}")
    skeleton, motion = state.skeleton, state.motion
    world, _ = motion_world(skeleton, motion)
    bind_world, _ = bind_pose(skeleton)
    arrays = skeleton_arrays(skeleton.names, skeleton.parents, world, bind_world,
                             motion.frame_numbers, motion.fps, skeleton.length_unit)
    WRITERS[fmt](path, arrays)
    click.echo(f"wrote {path}: {motion.n_frames} frames, {skeleton.n_joints} joints, "
               f"{os.path.getsize(path):,} bytes", err=True)
