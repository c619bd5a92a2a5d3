"""Human-readable summaries for 'mocapskin info' (formatting only; numbers come from the library)."""

from __future__ import annotations


def describe(skeleton, asf_path: str, motion=None, amc_path: str | None = None) -> str:
    """A multi-line summary of a skeleton and optionally a motion."""
    from skinning.kinematics import rest_height
    from skinning.roles import REQUIRED, ROLES

    n_dof = len(skeleton.root_order) + sum(len(d) for d in skeleton.dofs[1:])
    unit = "metres" if skeleton.length_unit == "m" else "ASF units"
    if skeleton.unit_note:                                   # BVH: the file's unit, given or guessed
        units = f"  units   file unit {skeleton.unit_note} = {skeleton.length_scale:.6g} m -> metres, angle deg"
    else:
        units = (f"  units   length x{skeleton.length_scale:.6g} -> {unit}, angle {skeleton.angle_unit}, "
                 f"mass {skeleton.mass:g}")
    roles = skeleton.roles
    missing = [r for r in REQUIRED if r not in roles]
    found = f"{len(roles)} of {len(ROLES)} found (in brackets below)" if roles else "none found"
    lines = [
        f"skeleton  {asf_path}",
        f"  joints  {skeleton.n_joints} ({n_dof} dof, root channels {' '.join(skeleton.root_order).upper()})",
        units,
        f"  height  {rest_height(skeleton):.3f} {skeleton.length_unit} in the rest pose (joint extent along Y)",
        f"  roles   {found}",
    ]
    if missing:
        lines.append(f"  missing roles {', '.join(missing)}: binding needs them (give --joint-map)")
    if motion is not None:
        first, last = int(motion.frame_numbers[0]), int(motion.frame_numbers[-1])
        lines += [
            f"motion    {amc_path}",
            f"  frames  {motion.n_frames} (numbers {first}..{last}) at {motion.fps:g} fps = "
            f"{motion.duration:.2f} s" + (f" (Frame Time {motion.frame_time:.9g} s)" if motion.frame_time else ""),
        ]
    width = max(len(n) for n in skeleton.names)
    lines.append("  joint".ljust(width + 4) + "  parent".ljust(width + 3) + "  dof")
    for j, name in enumerate(skeleton.names):
        parent = skeleton.names[skeleton.parents[j]] if skeleton.parents[j] >= 0 else "-"
        # BVH channels in file order (stored reversed, in the ASF's application order)
        own = skeleton.dofs[j][::-1] if skeleton.unit_note else skeleton.dofs[j]
        dofs = " ".join(skeleton.root_order) if j == 0 else (" ".join(own) or "-")
        role = skeleton.role_of(j)
        lines.append(f"    {name.ljust(width)}  {parent.ljust(width)}  {dofs}" + (f"  [{role}]" if role else ""))
    return "\n".join(lines)
