"""Human-readable summaries for 'mocapskin info' (formatting only; numbers come from the library)."""

from __future__ import annotations

#: Frame runs shown per joint by 'info', and joints named in the chain's one line.
RUNS_SHOWN = 4
JOINTS_NAMED = 6


def describe(skeleton, asf_path: str, motion=None, amc_path: str | None = None, extreme_deg: float = 150.0) -> str:
    """A multi-line summary of a skeleton and optionally a motion (with the joints past
    ``extreme_deg`` or the skeleton's limits: :func:`skinning.extremes.find_extremes`)."""
    import numpy as np

    from skinning.align import axis_name, stance, stance_notes
    from skinning.extremes import floor_height
    from skinning.kinematics import rest_height
    from skinning.roles import REQUIRED, ROLES

    if skeleton.channels:                                    # BVH: every channel, in file order
        n_dof, root_channels = sum(len(c) for c in skeleton.channels), skeleton.channels[0]
    else:
        n_dof, root_channels = len(skeleton.root_order) + sum(len(d) for d in skeleton.dofs[1:]), skeleton.root_order
    unit = "metres" if skeleton.length_unit == "m" else "ASF units"
    if skeleton.unit_note:                                   # BVH: the file's unit, given or guessed
        units = f"  units   file unit {skeleton.unit_note} = {skeleton.length_scale:.6g} m -> metres, angle deg"
    else:
        units = (f"  units   length x{skeleton.length_scale:.6g} -> {unit}, angle {skeleton.angle_unit}, "
                 f"mass {skeleton.mass:g}")
    standing = stance(skeleton)
    turn = standing.turn
    up = int(np.argmax(np.abs(turn[1])))
    roles = skeleton.roles
    missing = [r for r in REQUIRED if r not in roles]
    found = f"{len(roles)} of {len(ROLES)} found (in brackets below)" if roles else "none found"
    lines = [
        f"skeleton  {asf_path}",
        f"  joints  {skeleton.n_joints} ({n_dof} dof, root channels {' '.join(root_channels).upper() or '-'})",
        units,
        f"  height  {rest_height(skeleton, up):.3f} {skeleton.length_unit} in the rest pose (joint extent along "
        f"{'XYZ'[up]})",
        f"  roles   {found}",
    ]
    lines += [f"  rest    {note}" for note in stance_notes(standing)]
    if standing.stands and not np.allclose(turn, np.eye(3)):
        lines.append(f"  axes    up {axis_name(turn[1])}, facing {axis_name(turn[2])} "
                     "(bind turns it to Y up, facing +Z)")
    if missing:
        lines.append(f"  missing roles {', '.join(missing)}: binding needs them (give --joint-map)")
    if motion is not None and not motion.n_frames:            # a BVH rig without motion
        lines += [f"motion    {amc_path}", "  frames  0 (Frames: 0: a rig without motion)"]
        motion = None
    if motion is not None:
        first, last = int(motion.frame_numbers[0]), int(motion.frame_numbers[-1])
        gaps = last - first + 1 - motion.n_frames
        lines += [
            f"motion    {amc_path}",
            f"  frames  {motion.n_frames} (numbers {first}..{last}{f', {gaps} missing' if gaps else ''}) at "
            f"{motion.fps:g} fps = "
            f"{motion.duration:.2f} s" + (f" (Frame Time {motion.frame_time:.9g} s)" if motion.frame_time else ""),
            f"  floor   the lowest joint {floor_height(skeleton, motion, turn[1]):+.3f} m from height 0 along "
            f"{axis_name(turn[1])} (median over frames; bind stands the mesh's floor at 0)",
        ]
    width = max(len(n) for n in skeleton.names)
    lines.append("  joint".ljust(width + 4) + "  parent".ljust(width + 3) + "  dof")
    for j, name in enumerate(skeleton.names):
        parent = skeleton.names[skeleton.parents[j]] if skeleton.parents[j] >= 0 else "-"
        if skeleton.channels:
            dofs = " ".join(skeleton.channels[j]) or "-"
        else:
            dofs = " ".join(skeleton.root_order) if j == 0 else (" ".join(skeleton.dofs[j]) or "-")
        role = skeleton.role_of(j)
        lines.append(f"    {name.ljust(width)}  {parent.ljust(width)}  {dofs}" + (f"  [{role}]" if role else ""))
    if motion is not None:
        from skinning.extremes import find_extremes

        lines += extremes_lines(find_extremes(skeleton, motion, extreme_deg), width)
    return "\n".join(lines)


def _runs_text(runs) -> str:
    shown = ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs[:RUNS_SHOWN])
    more = len(runs) - RUNS_SHOWN
    return shown + (f" and {more} more run{'s' if more > 1 else ''}" if more > 0 else "")


def _what(extreme) -> str:
    if extreme.cause == "rotation":
        return f"rotation {extreme.peak_deg:.1f} deg"
    low, high = extreme.limit_deg
    return f"{extreme.cause} {extreme.peak_deg:.1f} deg, limits {low:g}..{high:g}"


def extremes_lines(extremes, width: int = 0) -> list:
    """'info' lines: each joint past the threshold or its limits, its worst value and frame runs."""
    head = (f"past the limits (rotation from the parent over {extremes.threshold_deg:g} deg, or a channel outside "
            f"the skeleton's limits): {extremes.n_flagged} of {len(extremes.flagged)} frames")
    if not extremes.found:
        return [head.split(":")[0] + ": none"]
    lines = [head]
    for e in extremes.found:
        plural = "s" if e.frames != 1 else ""
        lines.append(f"    {e.joint.ljust(width)}  {_what(e)} @{e.peak_frame}; {e.frames} frame{plural}: "
                     f"{_runs_text(e.runs)}")
    return lines


def extremes_line(extremes) -> str:
    """The chain's one line: how many frames have joints past the limits, and which."""
    def named(found):
        ranked = sorted(found, key=lambda e: -e.frames)
        text = ", ".join(f"{e.joint}{'' if e.cause == 'rotation' else ' ' + e.cause} ({e.frames} frames)"
                         for e in ranked[:JOINTS_NAMED])
        more = len(ranked) - JOINTS_NAMED
        return (text + (f" and {more} more" if more > 0 else "")) or "none"

    if not extremes.found:
        return (f"past the limits: no frame of {len(extremes.flagged)} (no joint rotated over "
                f"{extremes.threshold_deg:g} deg from its parent, none outside the skeleton's limits)")
    rotations = [e for e in extremes.found if e.cause == "rotation"]
    limits = [e for e in extremes.found if e.cause != "rotation"]
    return (f"past the limits in {extremes.n_flagged} of {len(extremes.flagged)} frames: rotated over "
            f"{extremes.threshold_deg:g} deg from the parent: {named(rotations)}; outside the skeleton's limits: "
            f"{named(limits)} ('mocapskin info' lists the frame ranges)")

