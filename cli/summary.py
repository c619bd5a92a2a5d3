"""Human-readable summaries for 'mocapskin info' (formatting only; numbers come from the library)."""

from __future__ import annotations


def describe(skeleton, asf_path: str, motion=None, amc_path: str | None = None) -> str:
    """A multi-line summary of a skeleton and optionally a motion."""
    from skinning.kinematics import rest_height

    n_dof = len(skeleton.root_order) + sum(len(d) for d in skeleton.dofs[1:])
    unit = "metres" if skeleton.length_unit == "m" else "ASF units"
    lines = [
        f"skeleton  {asf_path}",
        f"  joints  {skeleton.n_joints} ({n_dof} dof, root channels {' '.join(skeleton.root_order).upper()})",
        f"  units   length x{skeleton.length_scale:.6g} -> {unit}, angle {skeleton.angle_unit}, "
        f"mass {skeleton.mass:g}",
        f"  height  {rest_height(skeleton):.3f} {skeleton.length_unit} in the rest pose (joint extent along Y)",
    ]
    if motion is not None:
        first, last = int(motion.frame_numbers[0]), int(motion.frame_numbers[-1])
        lines += [
            f"motion    {amc_path}",
            f"  frames  {motion.n_frames} (numbers {first}..{last}) at {motion.fps:g} fps = "
            f"{motion.duration:.2f} s",
        ]
    width = max(len(n) for n in skeleton.names)
    lines.append("  joint".ljust(width + 4) + "  parent".ljust(width + 3) + "  dof")
    for j, name in enumerate(skeleton.names):
        parent = skeleton.names[skeleton.parents[j]] if skeleton.parents[j] >= 0 else "-"
        dofs = " ".join(skeleton.root_order) if j == 0 else (" ".join(skeleton.dofs[j]) or "-")
        lines.append(f"    {name.ljust(width)}  {parent.ljust(width)}  {dofs}")
    return "\n".join(lines)
