"""Compiled skinning kernels (C, :mod:`skinning._native`), the fast path of :mod:`skinning.deform`.

Layout, first chosen by measurement on a 2-core AVX-512 machine and measured again on this project's
2-core AVX2 one (50k vertices, K = 4, 200 frames): the parallel loop runs over blocks of
:data:`BLOCK` vertices; for each vertex the work is vectorised **over frames**. The per-frame joint
tables are passed in groups of 16 frames, (J, G, C, 16) (C = 12 for 3x4 matrices, 8 for dual
quaternions, 16 for CoR's matrix and quaternion; G = the frames / 16 rounded up; 64-byte aligned),
so for a vertex's k-th joint a group's C rows are one contiguous run (rows a whole chunk apart, as
before, made C separate streams per influence; see deform._frames_last for what grouping gained). A
method holds the blend of one vector of frames (8 with AVX2, 16 with AVX-512) in registers over all
the vertex's influences and finishes those frames there. Results go to a block buffer (F, BLOCK, 3)
copied out frame by frame as contiguous runs. Earlier layouts measured: vertex-outer with frames
inside and strided writes 47 M vertex-frames/s (LBS); frames outer, vertices inner 73 M (LBS), 70-75
M (DQBS) — scalar code, since LLVM does not vectorise the per-vertex gathers; frames-last with the
blend of a whole chunk accumulated in memory, influence by influence, 160 M (LBS), 98 M (DQBS), 102
M (CoR, per-bone signs) on the 2-core AVX2 machine; in registers there, 181 M, 125 M and 123 M;
grouped, with DQBS's square root and the first influence's multiply saved: CoR / LBS 0.71-0.72 ->
0.74-0.75, DQBS's cost 1.28-1.29 -> 1.14-1.23x LBS's (bench_skin.py, the two builds taking turns;
README).

All arrays are float32 / int32 and C-contiguous; :mod:`skinning.deform` prepares them. Its numpy
functions are the reference these must agree with (tests compare them to 1e-5).

**Exact per frame.** A frame's result must not depend on where it sits in its chunk (a
``--resume`` or a re-run clip skins only the missing frames, so the same frame lands elsewhere).
Full ``fastmath`` breaks that: with reassociation and approximate reciprocals the SIMD body and
the scalar remainder of a frame loop round differently (measured: hundreds of differing frames
in windows of one clip, on AVX2 and AVX-512 machines alike), and a resumed export differed from
an uninterrupted one in the last bit. The kernels are
built with plain IEEE arithmetic (no fast-math, no contraction; :data:`skinning._native.FLAGS`),
so every lane rounds alike, on any vector width. Loops whose vectorisation needed reassociation
are written without it (the hemisphere signs are a lane-wise select), which keeps the speed
(bench/bench_skin.py).

Each function here checks nothing: :mod:`skinning.deform` passes C-contiguous float32 / int32
arrays of the documented shapes. The work is split over vertices (frames for the bounds) on
:func:`thread_count` threads.
"""

from __future__ import annotations

from skinning._native import address, library, parallel, thread_count  # noqa: F401 - thread_count re-exported

#: Vertices per block of the kernels' loops (the C file's BLOCK).
BLOCK = 128
#: Frames per group of the joint tables, (J, G, C, GROUP) (the C file's GROUP).
GROUP = 16


def _frames(table) -> int:
    """The frames a (J, G, C, GROUP) table holds, padding included (the kernels' S)."""
    return GROUP * table.shape[1]


def lbs_points(rest, joints, weights, table, out):
    """out[f, v] = (sum_k w_vk M_f[j_vk]) @ [rest_v, 1]; table (J, G, 12, 16): row-major 3x4 (frames
    in groups of 16, deform._frames_last)."""
    lbs_points_normals(rest, None, joints, weights, table, out, None)


def lbs_points_normals(rest, rest_normals, joints, weights, table, out, out_normals):
    """LBS of points, and of normals (if given) by the cofactor (det x inverse transpose) of the blend."""
    V, K = joints.shape
    parallel(library().lbs, V, address(rest), address(rest_normals), address(joints), address(weights), V, K,
             address(table), out.shape[0], _frames(table), address(out), address(out_normals), align=BLOCK)


def dqbs_points(rest, joints, weights, table, out, running_sum):
    """Dual quaternion blend skinning of points; table (J, G, 8, 16) = (real wxyz, dual wxyz);
    ``running_sum``: Blender's per-vertex sign rule (else the table's signs are used as they are)."""
    dqbs_points_normals(rest, None, joints, weights, table, out, None, running_sum)


def dqbs_points_normals(rest, rest_normals, joints, weights, table, out, out_normals, running_sum):
    """DQBS of points, and of normals (if given) by the blended rotation only."""
    V, K = joints.shape
    parallel(library().dqbs, V, address(rest), address(rest_normals), address(joints), address(weights), V, K,
             address(table), out.shape[0], _frames(table), address(out), address(out_normals),
             int(bool(running_sum)), align=BLOCK)


def cor_points(rest, centres, joints, weights, table, out, running_sum):
    """Centre-of-rotation skinning of points: v' = R (v - p*) + M~ [p*, 1], R from the blended
    quaternion, M~ the LBS blend; table (J, G, 16, 16) = (row-major 3x4, quaternion wxyz)."""
    cor_points_normals(rest, centres, None, joints, weights, table, out, None, running_sum)


def cor_points_normals(rest, centres, rest_normals, joints, weights, table, out, out_normals, running_sum):
    """CoR skinning of points, and of normals (if given) by the blended rotation R."""
    V, K = joints.shape
    parallel(library().cor, V, address(rest), address(centres), address(rest_normals), address(joints),
             address(weights), V, K, address(table), out.shape[0], _frames(table), address(out),
             address(out_normals), int(bool(running_sum)), align=BLOCK)


def frame_bounds(points, out):
    """out[f] = (min, max) over the vertices of points[f]; points (F, V, 3) float32, out (F, 2, 3)
    float32. :func:`skinning.geometry.frame_bounds` is the numpy reference."""
    F, V = points.shape[0], points.shape[1]
    parallel(library().frame_bounds, F, address(points), V, address(out), align=1, grain=max(1, 4096 // max(V, 1)))
