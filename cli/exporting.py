"""The export stage: hands the chain's stream to the format writers in skinning.exchange."""

from __future__ import annotations

import os
import sys
import time

import click

from cli.pipeline import Pipeline


def _progress(length: int, label: str):
    """A progress bar on stderr when it is a terminal; otherwise a no-op context."""
    if sys.stderr.isatty():
        return click.progressbar(length=length, label=label, file=sys.stderr, show_pos=True, show_eta=True)
    return _Silent()


class _Silent:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, n):
        pass


def export(state: Pipeline, fmt: str, path: str) -> None:
    """Write ``state`` as ``fmt`` to ``path`` and print a one-line summary on stderr."""
    import numpy as np

    from skinning import stream
    from skinning.exchange import WRITERS
    from skinning.exchange.npz import skeleton_arrays
    from skinning.exchange.obj import triangulate
    from skinning.kinematics import bind_pose

    state.require_motion(f"export {fmt}")
    started = time.perf_counter()
    skeleton, motion, binding = state.skeleton, state.motion, state.binding
    methods = state.methods if binding is not None else ()
    worlds = []

    def pieces():
        with _progress(motion.n_frames, f"export {fmt}") as bar:
            for chunk in stream.frames(skeleton, motion, binding, methods, state.normals, state.chunk_frames):
                worlds.append(chunk.joint_world)
                piece = {}
                for method, (points, normals) in chunk.skinned.items():
                    piece[f"vertices_{method}"] = points
                    if normals is not None:
                        piece[f"normals_{method}"] = normals
                bar.update(len(chunk.frame_numbers))
                yield piece

    chunked = {}
    for method in methods:
        chunked[f"vertices_{method}"] = (np.float32, (binding.mesh.n_vertices, 3))
        if state.normals:
            chunked[f"normals_{method}"] = (np.float32, (binding.mesh.n_vertices, 3))

    # write_npz reads `arrays` only after the stream is exhausted, so the per-frame joint
    # transforms collected on the way can go in with the small arrays.
    arrays: dict = {}

    def stream_then_finish():
        yield from pieces()
        bind_world = binding.bind_world if binding is not None else bind_pose(skeleton)[0]
        arrays.update(skeleton_arrays(skeleton.names, skeleton.parents, np.concatenate(worlds), bind_world,
                                      motion.frame_numbers, motion.fps, skeleton.length_unit))
        if binding is not None:
            mesh = binding.mesh
            arrays.update(rest_vertices=mesh.vertices, faces=triangulate(mesh.face_offsets, mesh.face_vertices),
                          influence_joints=binding.weights.joints, influence_weights=binding.weights.weights)

    WRITERS[fmt](path, arrays, chunked=chunked, chunks=stream_then_finish())
    size = os.path.getsize(path)
    what = f", {binding.mesh.n_vertices} vertices x {'+'.join(methods)}" if methods else ""
    click.echo(f"wrote {path}: {motion.n_frames} frames, {skeleton.n_joints} joints{what}, {size:,} bytes "
               f"in {time.perf_counter() - started:.2f} s", err=True)
