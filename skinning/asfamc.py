"""Acclaim ASF (skeleton) and AMC (motion) text -> :class:`Skeleton`, :class:`Motion`, and back.

Written to the Acclaim spec (v1.10), not just to the CMU files:

* ASF sections in any order; ``#`` comments; commas and parentheses count as white space;
  CRLF, CR or LF end lines (nothing else does: a vertical tab or form feed is white space
  within a line); numbers in plain decimal or C-runtime syntax such as ``6.33626e-015`` (not
  Python's ``1_000``; ``inf`` only in limits); ``:units`` (``mass``, ``length``,
  ``angle deg|rad``); ``:root`` (``order``, ``axis``, ``position``, ``orientation``); every
  ``:bonedata`` block (``id name direction length axis dof limits bodymass cofmass``, ``dof``
  any subset and order of ``rx ry rz``); ``:hierarchy``; ``:version :name :documentation
  :skin`` are read and ignored. Translation dofs (``tx ty tz l``) on bones are rejected with a
  clear message (the root's translation is supported through its ``order`` line).
* AMC: comments, ``:FULLY-SPECIFIED``, ``:DEGREES`` / ``:RADIANS`` (neither: the ASF's
  ``angle`` unit), numbered frames (strictly increasing), bone lines in any order within a
  frame. Angles are not wrapped.

Units: lengths are converted to metres by default (ASF value x 0.0254 / ``:units length``), or
kept in ASF units with ``length_unit="asf"``. Angles become radians.

Every malformed input raises :class:`ParseError` naming the file, the line and what was
expected; so does a line over :data:`~skinning.exchange.text.MAX_LINE` characters, a ``:units
length`` outside :data:`UNIT_RANGE`, and lengths of :data:`MAX_LENGTH` or more. Words of the
file are quoted clipped to 40 characters, so every message is one short line. Parsing an AMC is
vectorised: one pass over the lines collects tokens, then numpy does conversion, validation and
placement.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from skinning.errors import MocapskinError, ParseError
from skinning.exchange.text import (
    ASCII_TOKEN,
    PLAIN_NUMBER,
    check_line_lengths,
    comment_hint,
    plain_numbers,
    quote,
    read_text,
    strip_comment,
)
from skinning.types import ROTATION_DOFS, Motion, Skeleton

#: Metres per inch: ASF length units are inches / ``:units length``.
METRES_PER_INCH = 0.0254

_ASF_SECTIONS = ("version", "name", "units", "documentation", "root", "bonedata", "hierarchy", "skin")
_ROOT_CHANNELS = ("tx", "ty", "tz", "rx", "ry", "rz")
_TRANSLATION_DOFS = ("tx", "ty", "tz", "l")
_BONE_KEYS = ("begin", "end", "id", "name", "direction", "length", "axis", "dof", "limits", "bodymass", "cofmass")
_WHITESPACE_TABLE = str.maketrans({",": " ", "(": " ", ")": " "})
#: ``:units length`` accepted (CMU: 0.45): outside it lengths in metres are absurd or not finite.
UNIT_RANGE = (1e-6, 1e6)
#: Lengths (bone lengths, the root's position and translation, in the skeleton's length unit) at
#: or above this are refused: no capture is that large, and sums of them could overflow.
MAX_LENGTH = 1e12
_INFINITIES = {"inf": math.inf, "+inf": math.inf, "-inf": -math.inf,
               "infinity": math.inf, "+infinity": math.inf, "-infinity": -math.inf}
_FRAME_NUMBER = re.compile(r"[0-9]+\Z")
#: Frame numbers and ids have at most this many digits (they fit int64).
_MAX_DIGITS = 18
_ODD_WHITESPACE = ("\x1c", "\x1d", "\x1e", "\x1f")


def _number(token: str, source: str, line: int, what: str, allow_inf: bool = False) -> float:
    if not PLAIN_NUMBER.match(token):
        low = token.lower()
        if allow_inf and low in _INFINITIES:
            return _INFINITIES[low]
        if low.lstrip("+-") in ("nan", "inf", "infinity"):
            raise ParseError(source, line, f"expected a finite number for {what}, got {quote(token)}")
        raise ParseError(source, line, f"expected a number for {what}, got {quote(token)}{comment_hint(token)}")
    value = float(token)
    if math.isinf(value) and not allow_inf:
        raise ParseError(source, line, f"expected a finite number for {what}, got {quote(token)}")
    return value


def _lines(text: str, source: str) -> list:
    """The lines of ``text``: only LF, CRLF and CR end a line (``str.splitlines`` would also split
    at a vertical tab, a form feed and more); raises for a line over MAX_LINE characters."""
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    check_line_lengths(text, source)
    lines = text.split("\n")
    if lines[-1] == "":
        lines.pop()
    return lines


def _splitter(text: str):
    """``str.split`` for ordinary text; for text with other Unicode white space (``str.split``
    splits at U+001C..U+001F, U+00A0, U+2028 ...) a split at the formats' white space only."""
    if text.isascii() and not any(c in text for c in _ODD_WHITESPACE):
        return str.split
    return ASCII_TOKEN.findall


def _numbers(tokens: list, n: int, source: str, line: int, what: str) -> list:
    if len(tokens) != n:
        raise ParseError(source, line, f"expected {n} numbers for {what}, got {len(tokens)}")
    return [_number(t, source, line, what) for t in tokens]


def _euler_order(token: str, source: str, line: int) -> str:
    order = token.upper()
    if len(order) != 3 or sorted(order) != ["X", "Y", "Z"]:
        raise ParseError(source, line, f"expected an axis order such as XYZ, got {quote(token)}")
    return order


def in_order(xyz, order: str) -> list:
    """The angles about X, Y and Z (``axis AX AY AZ ORDER``, ``orientation X Y Z``: the numbers are
    always those of X, Y and Z; the order is how they are applied) listed in ``order``, as
    :attr:`Skeleton.axis_angles` keeps them: ``axis 90 0 0 ZYX`` is 90 degrees about X, applied
    after Z and Y."""
    return [xyz["XYZ".index(letter)] for letter in order]


def by_axis(angles, order: str) -> list:
    """:func:`in_order`'s inverse: angles listed in ``order`` -> about X, Y and Z."""
    xyz = [0.0, 0.0, 0.0]
    for letter, angle in zip(order, angles):
        xyz["XYZ".index(letter)] = angle
    return xyz


# --------------------------------------------------------------------------------------- ASF


@dataclass
class _Bone:
    line: int
    name: str | None = None
    name_line: int | None = None
    id: int | None = None
    direction: list | None = None
    length: float | None = None
    axis: list | None = None
    axis_order: str | None = None
    dofs: tuple = ()
    limits: list = field(default_factory=list)


def _starts_section(raw: str) -> bool:
    """True when ``raw`` opens one of the ASF's sections (``:root``, ``:BONEDATA`` ...): within
    :documentation, the only lines that are not free text (which may hold ``:note`` of its own)."""
    word = raw.split(None, 1)[0] if raw.strip() else ""
    return word.startswith(":") and word[1:].lower() in _ASF_SECTIONS


def _asf_sections(text: str, source: str) -> dict:
    """Split ASF text into ``{section: (line, header_tokens, [(line, tokens), ...])}``."""
    sections: dict = {}
    current = None
    split = _splitter(text)
    for number, raw in enumerate(_lines(text, source), start=1):
        if current is not None and current[0] == "documentation" and not _starts_section(raw):
            continue  # free text, a ':' of its own included
        body = strip_comment(raw).translate(_WHITESPACE_TABLE)
        tokens = split(body)
        if not tokens:
            continue
        if tokens[0].startswith(":"):
            name = tokens[0][1:].lower()
            if name not in _ASF_SECTIONS:
                raise ParseError(source, number, f"unknown section {quote(tokens[0])} (expected one of "
                                 + " ".join(":" + s for s in _ASF_SECTIONS) + ")")
            if name in sections:
                raise ParseError(source, number, f"section :{name} appears twice "
                                 f"(first at line {sections[name][0]})")
            current = (name, [])
            sections[name] = (number, tokens[1:], current[1])
        elif current is None:
            raise ParseError(source, number, f"expected a section keyword such as :version, got {quote(tokens[0])}")
        else:
            current[1].append((number, tokens))
    return sections


def _parse_units(section, source: str) -> tuple:
    mass, length, angle = 1.0, 1.0, "deg"
    if section is None:
        return mass, length, angle
    for line, tokens in section[2]:
        key = tokens[0].lower()
        if len(tokens) != 2:
            raise ParseError(source, line, f"expected ':units' entry '{key} VALUE', got {len(tokens) - 1} values")
        if key == "mass":
            mass = _number(tokens[1], source, line, "mass")
        elif key == "length":
            length = _number(tokens[1], source, line, "length")
            if not UNIT_RANGE[0] <= length <= UNIT_RANGE[1]:
                raise ParseError(source, line, f"expected a length unit between {UNIT_RANGE[0]:g} and "
                                 f"{UNIT_RANGE[1]:g} (CMU: 0.45), got {quote(tokens[1])}")
        elif key == "angle":
            angle = tokens[1].lower()
            if angle not in ("deg", "rad"):
                raise ParseError(source, line, f"expected 'angle deg' or 'angle rad', got {quote(tokens[1])}")
        else:
            raise ParseError(source, line, f"unknown :units entry {quote(tokens[0])} (expected mass, length, angle)")
    return mass, length, angle


def _parse_root(section, source: str, to_rad: float) -> tuple:
    if section is None:
        raise ParseError(source, None, "missing section :root (the skeleton has no root)")
    order = None
    axis_order, position, orientation = "XYZ", [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    for line, tokens in section[2]:
        key, args = tokens[0].lower(), tokens[1:]
        if key == "order":
            order = tuple(a.lower() for a in args)
            for channel in order:
                if channel not in _ROOT_CHANNELS:
                    raise ParseError(source, line, f"expected root channels among TX TY TZ RX RY RZ, "
                                     f"got {quote(channel.upper())}")
            if len(set(order)) != len(order):
                raise ParseError(source, line, "root order repeats a channel")
        elif key == "axis":
            if len(args) != 1:
                raise ParseError(source, line, "expected 'axis ORDER' such as 'axis XYZ'")
            axis_order = _euler_order(args[0], source, line)
        elif key == "position":
            position = _numbers(args, 3, source, line, "root position")
        elif key == "orientation":
            orientation = _numbers(args, 3, source, line, "root orientation")
        else:
            raise ParseError(source, line, f"unknown :root entry {quote(tokens[0])} "
                             "(expected order, axis, position, orientation)")
    if order is None:
        raise ParseError(source, section[0], "the :root section has no 'order' line")
    orientation = in_order([a * to_rad for a in orientation], axis_order)
    return order, axis_order, position, orientation


def _parse_bonedata(section, source: str, to_rad: float) -> list:
    if section is None:
        raise ParseError(source, None, "missing section :bonedata")
    bones: list = []
    bone = None
    limits_open = 0  # limit pairs still expected on continuation lines
    for line, tokens in section[2]:
        key = tokens[0].lower()
        if limits_open and key not in _BONE_KEYS:
            numbers = tokens
        else:
            numbers = None
            limits_open = 0
        if key == "begin":
            if bone is not None:
                raise ParseError(source, line, f"expected 'end' of the bone that begins at line {bone.line}, "
                                 "got 'begin'")
            bone = _Bone(line=line)
            continue
        if bone is None:
            raise ParseError(source, line, f"expected 'begin' of a bone in :bonedata, got {quote(tokens[0])}")
        if numbers is not None:
            limits_open = _add_limits(bone, numbers, source, line, to_rad)
            continue
        args = tokens[1:]
        if key == "end":
            _check_bone(bone, source, line)
            bones.append(bone)
            bone = None
        elif key == "id":
            if len(args) != 1 or not re.fullmatch(rf"[+-]?[0-9]{{1,{_MAX_DIGITS}}}", args[0]):
                raise ParseError(source, line, f"expected 'id INTEGER' (at most {_MAX_DIGITS} digits)")
            bone.id = int(args[0])
        elif key == "name":
            if len(args) != 1:
                raise ParseError(source, line, "expected 'name NAME' (one word)")
            bone.name, bone.name_line = args[0], line
        elif key == "direction":
            bone.direction = _numbers(args, 3, source, line, "direction")
            if not any(bone.direction):
                raise ParseError(source, line, "expected a non-zero direction vector")
        elif key == "length":
            (bone.length,) = _numbers(args, 1, source, line, "length")
            if bone.length < 0:
                raise ParseError(source, line, f"expected a non-negative length, got {quote(args[0])}")
        elif key == "axis":
            if len(args) != 4:
                raise ParseError(source, line, "expected 'axis AX AY AZ ORDER', e.g. 'axis 0 0 20 XYZ'")
            bone.axis_order = _euler_order(args[3], source, line)
            bone.axis = in_order([a * to_rad for a in _numbers(args[:3], 3, source, line, "axis")], bone.axis_order)
        elif key == "dof":
            dofs = tuple(a.lower() for a in args)
            for dof in dofs:
                if dof in _TRANSLATION_DOFS:
                    raise ParseError(source, line, f"translation dof {quote(dof)} on a bone is not supported "
                                     "(only rx ry rz; the root translates through its order line)")
                if dof not in ROTATION_DOFS:
                    raise ParseError(source, line, f"expected dofs among rx ry rz, got {quote(dof)}")
            if len(set(dofs)) != len(dofs):
                raise ParseError(source, line, "dof line repeats a channel")
            bone.dofs = dofs
        elif key == "limits":
            limits_open = _add_limits(bone, args, source, line, to_rad)
        elif key in ("bodymass", "cofmass"):
            _numbers(args, 1, source, line, key)
        else:
            raise ParseError(source, line, f"unknown bone entry {quote(tokens[0])} (expected id, name, direction, "
                             "length, axis, dof, limits, bodymass, cofmass or end)")
    if bone is not None:
        raise ParseError(source, bone.line, "bone block has no 'end' (file truncated?)")
    return bones


def _add_limits(bone: _Bone, tokens: list, source: str, line: int, to_rad: float) -> int:
    """Add limit pairs from one line; return how many pairs are still expected."""
    if len(tokens) % 2:
        raise ParseError(source, line, "expected limits as pairs '(MIN MAX)'")
    if not bone.dofs:
        raise ParseError(source, line, "expected a 'dof' line before 'limits'")
    values = [_number(t, source, line, "limits", allow_inf=True) * to_rad for t in tokens]
    bone.limits.extend(zip(values[0::2], values[1::2]))
    expected = len(bone.dofs)
    if len(bone.limits) > expected:
        raise ParseError(source, line, f"expected {expected} limit pairs (one per dof), got {len(bone.limits)}")
    return expected - len(bone.limits)


def _check_bone(bone: _Bone, source: str, line: int) -> None:
    for attribute in ("name", "direction", "length", "axis"):
        if getattr(bone, attribute) is None:
            raise ParseError(source, bone.line, f"bone block has no {quote(attribute)} line")
    if bone.limits and len(bone.limits) != len(bone.dofs):
        raise ParseError(source, line, f"bone {quote(bone.name)}: expected {len(bone.dofs)} limit pairs, "
                         f"got {len(bone.limits)}")


def _parse_hierarchy(section, source: str, names: set) -> dict:
    """Return ``{child: (parent, line)}``."""
    if section is None:
        raise ParseError(source, None, "missing section :hierarchy")
    parent_of: dict = {}
    inside, closed = False, False
    for line, tokens in section[2]:
        key = tokens[0].lower()
        if key == "begin" and len(tokens) == 1 and not inside:
            inside = True
            continue
        if key == "end" and len(tokens) == 1 and inside:
            inside, closed = False, True
            continue
        if not inside:
            raise ParseError(source, line, f"expected 'begin' in :hierarchy, got {quote(tokens[0])}")
        parent = tokens[0]
        if parent != "root" and parent not in names:
            raise ParseError(source, line, f"hierarchy names unknown bone {quote(parent)}")
        if len(tokens) < 2:
            raise ParseError(source, line, f"expected 'PARENT CHILD ...', got only {quote(parent)}")
        for child in tokens[1:]:
            if child == "root":
                raise ParseError(source, line, "the root cannot be a child in the hierarchy")
            if child not in names:
                raise ParseError(source, line, f"hierarchy names unknown bone {quote(child)}")
            if child in parent_of and parent_of[child][0] == parent:
                raise ParseError(source, line, f"bone {quote(child)} is listed twice as a child of {quote(parent)} "
                                 f"(first at line {parent_of[child][1]})")
            if child in parent_of:
                raise ParseError(source, line, f"bone {quote(child)} has two parents "
                                 f"({quote(parent_of[child][0])} at line {parent_of[child][1]} and {quote(parent)})")
            parent_of[child] = (parent, line)
    if not closed:
        raise ParseError(source, section[0], "the :hierarchy section has no 'end' (file truncated?)")
    return parent_of


def _topological(bones: list, parent_of: dict, source: str) -> list:
    """Bones in depth-first pre-order from the root, children in file order."""
    children: dict = {"root": []}
    for bone in bones:
        children[bone.name] = []
    for bone in bones:
        if bone.name not in parent_of:
            raise ParseError(source, bone.name_line, f"bone {quote(bone.name)} is not attached in :hierarchy")
        children[parent_of[bone.name][0]].append(bone)
    order, stack = [], list(reversed(children["root"]))
    while stack:
        bone = stack.pop()
        order.append(bone)
        stack.extend(reversed(children[bone.name]))
    if len(order) != len(bones):
        stuck = next(b for b in bones if b not in order)
        raise ParseError(source, parent_of[stuck.name][1],
                         f"the hierarchy has a cycle through bone {quote(stuck.name)}")
    return order


def parse_asf(text: str, source: str = "<asf>", length_unit: str = "m") -> Skeleton:
    """Parse ASF text into a :class:`Skeleton`.

    Parameters
    ----------
    text : str
        The whole file.
    source : str
        File name used in error messages.
    length_unit : str
        ``"m"`` converts lengths to metres; ``"asf"`` keeps the file's units.
    """
    if length_unit not in ("m", "asf"):
        raise MocapskinError(f"length_unit must be 'm' or 'asf', not {length_unit!r}")
    sections = _asf_sections(text, source)
    if not sections:
        raise ParseError(source, None, "empty file: expected an ASF skeleton")
    mass, asf_length, angle = _parse_units(sections.get("units"), source)
    to_rad = math.pi / 180.0 if angle == "deg" else 1.0
    root_order, root_axis, root_position, root_orientation = _parse_root(sections.get("root"), source, to_rad)
    bones = _parse_bonedata(sections.get("bonedata"), source, to_rad)
    seen: dict = {}
    for bone in bones:
        if bone.name == "root":
            raise ParseError(source, bone.name_line, "a bone may not be named 'root'")
        if bone.name in seen:
            raise ParseError(source, bone.name_line,
                             f"duplicate bone {quote(bone.name)} (first at line {seen[bone.name]})")
        seen[bone.name] = bone.name_line
    parent_of = _parse_hierarchy(sections.get("hierarchy"), source, set(seen)) if bones else {}
    ordered = _topological(bones, parent_of, source)

    scale = METRES_PER_INCH / asf_length if length_unit == "m" else 1.0
    names = ("root",) + tuple(b.name for b in ordered)
    index = {name: i for i, name in enumerate(names)}
    parents = np.array([-1] + [index[parent_of[b.name][0]] for b in ordered], dtype=np.int64)
    directions = np.zeros((len(names), 3))
    for i, bone in enumerate(ordered, start=1):
        d = np.asarray(bone.direction, dtype=np.float64)
        d = d / np.abs(d).max()                # first to about 1: the norm of (1e200, 1e200, 0) overflows
        directions[i] = d / np.linalg.norm(d)
    lengths = np.array([0.0] + [b.length * scale for b in ordered])
    position = np.asarray(root_position, dtype=np.float64) * scale
    for bone, length in zip(ordered, lengths[1:]):
        if not length < MAX_LENGTH:
            raise ParseError(source, bone.line, f"bone {quote(bone.name)}: expected a length below {MAX_LENGTH:g} "
                             f"{length_unit}, got {length:g}")
    if not (np.abs(position) < MAX_LENGTH).all():
        raise ParseError(source, sections["root"][0], f"expected a root position below {MAX_LENGTH:g} {length_unit}")
    root_dofs = tuple(c for c in root_order if c in ROTATION_DOFS)
    limits = (np.zeros((0, 2)),) + tuple(np.asarray(b.limits, dtype=np.float64).reshape(-1, 2) for b in ordered)
    skeleton = Skeleton(
        names=names,
        parents=parents,
        directions=directions,
        lengths=lengths,
        axis_angles=np.array([root_orientation] + [b.axis for b in ordered], dtype=np.float64),
        axis_orders=(root_axis,) + tuple(b.axis_order for b in ordered),
        dofs=(root_dofs,) + tuple(b.dofs for b in ordered),
        limits=limits,
        root_order=root_order,
        root_position=position,
        length_unit=length_unit,
        length_scale=scale,
        metres_per_unit=1.0 if length_unit == "m" else METRES_PER_INCH / asf_length,
        mass=mass,
        angle_unit=angle,
        ids=np.array([0] + [b.id if b.id is not None else i for i, b in enumerate(ordered, 1)], dtype=np.int64),
        source=source,
    )
    # Finite unit directions, finite angles and lengths below MAX_LENGTH: every pose's joints lie
    # within (J + 1) * MAX_LENGTH of the root's translation, so forward kinematics cannot overflow.
    if not all(np.isfinite(a).all() for a in (skeleton.directions, skeleton.axis_angles, skeleton.lengths)):
        raise ParseError(source, None, "the skeleton's directions, axes or lengths are not finite")
    return skeleton


def load_asf(path: str | os.PathLike, length_unit: str = "m") -> Skeleton:
    """Read and parse an ASF file (see :func:`parse_asf`)."""
    return parse_asf(read_text(path), source=str(path), length_unit=length_unit)


# --------------------------------------------------------------------------------------- AMC


def _channel_layout(skeleton: Skeleton) -> tuple:
    """Per joint: number of AMC values and the column of its first value in a frame row."""
    counts = np.array([len(skeleton.root_order)] + [len(d) for d in skeleton.dofs[1:]], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return counts, starts


def parse_amc(text: str, skeleton: Skeleton, source: str = "<amc>", fps: float = 120.0) -> Motion:
    """Parse AMC text against ``skeleton`` into a :class:`Motion` (vectorised over frames).

    A compiled scanner (:mod:`skinning._amcscan`) reads the frames in one pass over the bytes,
    for any layout; when it meets anything it does not handle (an unknown word, ``nan``, a very
    long number, a misplaced keyword) the Python scanner parses the file instead, and names the
    offending line in its error. Both feed the same vectorised checks.

    Parameters
    ----------
    text : str
        The whole file.
    skeleton : Skeleton
        From :func:`parse_asf`; gives the channels per bone, the angle and length units.
    source : str
        File name used in error messages.
    fps : float
        Frame rate (AMC files do not store it; CMU captures are 120 fps).
    """
    if not fps > 0 or math.isinf(fps):
        raise MocapskinError(f"fps must be a positive finite number, not {fps!r}")
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    lines = _lines(text, source)
    degrees, body = _amc_header(lines, source)
    counts, starts = _channel_layout(skeleton)
    records = _scan_compiled(text, lines, body, skeleton)
    if records is None:
        records = _scan_lines(lines, body, skeleton, source)
    frame_numbers, table = _assemble(records, skeleton, counts, starts, source)

    if degrees is None:
        degrees = skeleton.angle_unit == "deg"
    to_rad = math.pi / 180.0 if degrees else 1.0
    n_frames = frame_numbers.size
    angles = np.zeros((n_frames, skeleton.n_joints, 3))
    translation = np.zeros((n_frames, 3))
    rot = 0
    for c, channel in enumerate(skeleton.root_order):
        if channel in ROTATION_DOFS:
            angles[:, 0, rot] = table[:, c] * to_rad
            rot += 1
        else:
            translation[:, "xyz".index(channel[1])] = table[:, c] * skeleton.length_scale
            far = np.flatnonzero(~(np.abs(translation[:, "xyz".index(channel[1])]) < MAX_LENGTH))
            if far.size:
                f = int(far[0])
                root_line = np.asarray(records[4])[(np.asarray(records[2]) == 0) & (np.asarray(records[3]) == f)]
                raise ParseError(source, int(root_line[0]), f"frame {frame_numbers[f]}: expected a root "
                                 f"{channel.upper()} below {MAX_LENGTH:g} {skeleton.length_unit}, got {table[f, c]:g}")
    for j in range(1, skeleton.n_joints):
        n = counts[j]
        angles[:, j, :n] = table[:, starts[j]:starts[j] + n] * to_rad
    return Motion(frame_numbers=frame_numbers, root_translation=translation, angles=angles, fps=float(fps))


def _amc_header(lines: list, source: str) -> tuple:
    """Read the keyword lines before the first frame: (degrees or None, index of the first frame line)."""
    degrees, unit_line = None, None
    for i, raw in enumerate(lines):
        parts = ASCII_TOKEN.findall(strip_comment(raw))
        if not parts:
            continue
        head = parts[0]
        if _FRAME_NUMBER.match(head) and len(parts) == 1:
            return degrees, i
        if not head.startswith(":"):
            raise ParseError(source, i + 1, f"expected a frame number before any bone line, got {quote(head)}")
        keyword = head.upper()
        if keyword in (":DEGREES", ":RADIANS"):
            if degrees is not None and degrees != (keyword == ":DEGREES"):
                raise ParseError(source, i + 1, f"{head} after {':DEGREES' if degrees else ':RADIANS'} at line "
                                 f"{unit_line}: expected one angle unit")
            degrees, unit_line = keyword == ":DEGREES", i + 1
        elif keyword != ":FULLY-SPECIFIED":
            raise ParseError(source, i + 1, f"unknown AMC keyword {quote(head)} "
                             "(expected :FULLY-SPECIFIED, :DEGREES or :RADIANS)")
    raise ParseError(source, len(lines) or None, "no frames: expected a frame number followed by bone lines")


def _scan_compiled(text: str, lines: list, body: int, skeleton: Skeleton):
    """The compiled scanner's records (see :mod:`skinning._amcscan`) with 1-based file lines, or
    None when it gives up (the Python scanner then parses and explains)."""
    from skinning import _amcscan

    text = text.replace("\r\n", "\n").replace("\r", "\n") if "\r" in text else text
    if text.count("\n") + (not text.endswith("\n")) != len(lines):
        return None                      # lines split elsewhere than at LF: slow path
    head = sum(len(line) + 1 for line in lines[:body])          # lines[body] starts the frames
    data = text[head:]
    if not data.isascii():
        return None
    names = [(key, j) for j, name in enumerate(skeleton.names) if name.isascii()
             for key in (_amcscan.name_key(name),)]
    names.sort()
    keys = np.array([k for k, _ in names], dtype=np.int64)
    joints = np.array([j for _, j in names], dtype=np.int64)
    ok, numbers, frame_lines, rec_joint, rec_frame, rec_line, rec_count, values = _amcscan.scan(
        np.frombuffer(data.encode("ascii"), dtype=np.uint8), keys, joints, _amcscan.POW10)
    if not ok:
        return None
    first = body + 1
    return (numbers.tolist(), (frame_lines + first).tolist(), rec_joint, rec_frame, (rec_line + first).tolist(),
            rec_count, values)


def _scan_lines(lines: list, body: int, skeleton: Skeleton, source: str) -> tuple:
    """The Python scanner: any layout (bone lines in any order, comments anywhere); raises with
    the line for a word it does not know, a misplaced keyword or frame numbers out of order."""
    index = {name: j for j, name in enumerate(skeleton.names)}
    frame_numbers: list = []
    frame_lines: list = []
    rec_joint: list = []
    rec_frame: list = []
    rec_line: list = []
    rec_count: list = []
    values: list = []
    frame = -1
    split = _splitter("".join(lines[body:]))
    for number in range(body + 1, len(lines) + 1):
        raw = lines[number - 1]
        if "#" in raw:
            raw = strip_comment(raw)
        parts = split(raw)
        if not parts:
            continue
        head = parts[0]
        joint = index.get(head)
        if joint is not None:
            rec_joint.append(joint)
            rec_frame.append(frame)
            rec_line.append(number)
            rec_count.append(len(parts) - 1)
            values += parts[1:]
        elif _FRAME_NUMBER.match(head) and len(parts) == 1:
            if len(head) > _MAX_DIGITS:
                raise ParseError(source, number, f"expected a frame number of at most {_MAX_DIGITS} digits, "
                                 f"got {len(head)}")
            value = int(head)
            if frame_numbers and value <= frame_numbers[-1]:
                raise ParseError(source, number, f"expected a frame number above {frame_numbers[-1]}, got {value}")
            frame_numbers.append(value)
            frame_lines.append(number)
            frame += 1
        elif head.startswith(":"):
            raise ParseError(source, number, f"keyword {quote(head)} after the first frame")
        else:
            raise ParseError(source, number, f"bone {quote(head)} is not in the skeleton "
                             f"(expected a bone name or a frame number)")
    return frame_numbers, frame_lines, rec_joint, rec_frame, rec_line, rec_count, values


def _assemble(records: tuple, skeleton: Skeleton, counts: np.ndarray, starts: np.ndarray, source: str) -> tuple:
    """Check the scanned records (values per line, each bone once per frame, numbers finite) and
    place the values in a dense (F, P) table; raises ParseError naming the line."""
    frame_numbers, frame_lines, rec_joint, rec_frame, rec_line, rec_count, values = records
    n_frames, n_joints = len(frame_numbers), skeleton.n_joints
    rec_joint_a = np.asarray(rec_joint, dtype=np.int64)
    rec_frame_a = np.asarray(rec_frame, dtype=np.int64)
    rec_count_a = np.asarray(rec_count, dtype=np.int64)

    # Each line carries exactly as many values as its bone has channels.
    expected = counts[rec_joint_a]
    wrong = np.flatnonzero(rec_count_a != expected)
    if wrong.size:
        r = wrong[0]
        name = skeleton.names[rec_joint_a[r]]
        if expected[r] == 0:
            raise ParseError(source, rec_line[r], f"bone {quote(name)} has no dof in the skeleton and may not appear")
        raise ParseError(source, rec_line[r], f"bone {quote(name)} expects {expected[r]} values, got {rec_count_a[r]}")

    # Each bone with channels exactly once per frame.
    seen = np.bincount(rec_frame_a * n_joints + rec_joint_a, minlength=n_frames * n_joints).reshape(n_frames, n_joints)
    if (seen > 1).any():
        f, j = np.argwhere(seen > 1)[0]
        lines_of = [rec_line[r] for r in np.flatnonzero((rec_frame_a == f) & (rec_joint_a == j))]
        raise ParseError(source, lines_of[1], f"bone {quote(skeleton.names[j])} appears twice in frame "
                         f"{frame_numbers[f]} (first at line {lines_of[0]})")
    missing = (seen == 0) & (counts > 0)[None, :]
    if missing.any():
        f, j = np.argwhere(missing)[0]
        hint = "file truncated?" if f == n_frames - 1 else ("every frame lists every bone that has dofs, as "
                                                             ":FULLY-SPECIFIED says; a frame that leaves one out is "
                                                             "not read")
        raise ParseError(source, frame_lines[f], f"frame {frame_numbers[f]} has no line for bone "
                         f"{quote(skeleton.names[j])} ({hint})")

    if (np.diff(np.asarray(frame_numbers)) <= 0).any():
        k = int(np.flatnonzero(np.diff(np.asarray(frame_numbers)) <= 0)[0]) + 1
        raise ParseError(source, frame_lines[k], f"expected a frame number above {frame_numbers[k - 1]}, "
                         f"got {frame_numbers[k]}")
    flat = values if isinstance(values, np.ndarray) else _to_floats(values, rec_count_a, rec_line, source)
    # Place every value at (frame, column) of a dense (F, P) table, P = all channels.
    line_first = np.cumsum(rec_count_a) - rec_count_a
    within = np.arange(flat.size) - np.repeat(line_first, rec_count_a)
    table = np.empty((n_frames, int(counts.sum())))
    table[np.repeat(rec_frame_a, rec_count_a), np.repeat(starts[rec_joint_a], rec_count_a) + within] = flat
    return np.asarray(frame_numbers, dtype=np.int64), table


def _to_floats(values: list, counts: np.ndarray, lines: list, source: str) -> np.ndarray:
    """Convert value tokens to float64; a token that is not a plain finite number (see
    :func:`_number`: the compiled scanner's syntax) raises with its line."""
    try:
        flat = np.array(values, dtype=np.float64)
    except ValueError:
        flat = None
    if flat is not None and np.isfinite(flat).all() and plain_numbers(values):
        return flat
    first = np.cumsum(counts) - counts
    for k, token in enumerate(values):
        line = lines[int(np.searchsorted(first, k, side="right") - 1)]
        _number(token, source, line, "a channel value")
    # only characters of numbers, each token a number: numpy and float() agree, so not reached
    raise ParseError(source, None, "a channel value is not a number")  # pragma: no cover


def load_amc(path: str | os.PathLike, skeleton: Skeleton, fps: float = 120.0) -> Motion:
    """Read and parse an AMC file (see :func:`parse_amc`)."""
    return parse_amc(read_text(path), skeleton, source=str(path), fps=fps)


# ----------------------------------------------------------------------------------- writing


def _num(x: float) -> str:
    """Shortest text that reads back to the same float."""
    return repr(float(x))


def _number_formatter(digits: int | None):
    if digits is None:
        return _num
    return lambda x: f"{float(x):.{digits}g}"


def format_asf(skeleton: Skeleton, name: str = "mocapskin") -> str:
    """ASF text for ``skeleton`` (angles in degrees, lengths in ASF units), readable by
    :func:`parse_asf` and by other Acclaim readers."""
    deg = 180.0 / math.pi
    unit_length = METRES_PER_INCH / skeleton.length_scale if skeleton.length_unit == "m" else 1.0
    to_asf = 1.0 / skeleton.length_scale if skeleton.length_unit == "m" else 1.0
    out = [
        "# written by mocapskin",
        ":version 1.10",
        f":name {name}",
        ":units",
        f"  mass {_num(skeleton.mass)}",
        f"  length {_num(unit_length)}",
        "  angle deg",
        ":documentation",
        "  Acclaim skeleton written by mocapskin",
        ":root",
        "   order " + " ".join(c.upper() for c in skeleton.root_order),
        f"   axis {skeleton.axis_orders[0]}",
        "   position " + " ".join(_num(v * to_asf) for v in skeleton.root_position),
        "   orientation " + " ".join(_num(v * deg) for v in by_axis(skeleton.axis_angles[0], skeleton.axis_orders[0])),
        ":bonedata",
    ]
    for j in range(1, skeleton.n_joints):
        out += [
            "  begin",
            f"     id {int(skeleton.ids[j]) if skeleton.ids is not None else j}",
            f"     name {skeleton.names[j]}",
            "     direction " + " ".join(_num(v) for v in skeleton.directions[j]),
            f"     length {_num(skeleton.lengths[j] * to_asf)}",
            "     axis " + " ".join(_num(v * deg) for v in by_axis(skeleton.axis_angles[j], skeleton.axis_orders[j]))
            + f" {skeleton.axis_orders[j]}",
        ]
        if skeleton.dofs[j]:
            out.append("    dof " + " ".join(skeleton.dofs[j]))
            limits = skeleton.limits[j]
            for k, (lo, hi) in enumerate(limits):
                out.append(("    limits " if k == 0 else "           ") + f"({_num(lo * deg)} {_num(hi * deg)})")
        out.append("  end")
    out += [":hierarchy", "  begin"]
    for p in range(skeleton.n_joints):
        children = [skeleton.names[c] for c in np.flatnonzero(skeleton.parents == p)]
        if children:
            out.append(f"    {skeleton.names[p]} " + " ".join(children))
    out += ["  end", ""]
    return "\n".join(out)


def format_amc(skeleton: Skeleton, motion: Motion, digits: int | None = None) -> str:
    """AMC text (``:FULLY-SPECIFIED``, ``:DEGREES``) of ``motion`` for ``skeleton``.

    ``digits``: significant digits per value (capture software writes 6); None writes the
    shortest text that reads back exactly.
    """
    _num = _number_formatter(digits)
    deg = 180.0 / math.pi
    to_asf = 1.0 / skeleton.length_scale
    root_columns = []
    rot = 0
    for channel in skeleton.root_order:
        if channel in ROTATION_DOFS:
            root_columns.append(motion.angles[:, 0, rot] * deg)
            rot += 1
        else:
            root_columns.append(motion.root_translation[:, "xyz".index(channel[1])] * to_asf)
    out = ["# written by mocapskin", ":FULLY-SPECIFIED", ":DEGREES"]
    bones = [(j, skeleton.names[j], len(d)) for j, d in enumerate(skeleton.dofs) if j and d]
    for f, number in enumerate(motion.frame_numbers):
        out.append(str(int(number)))
        out.append("root " + " ".join(_num(c[f]) for c in root_columns))
        for j, name, n in bones:
            out.append(name + " " + " ".join(_num(v * deg) for v in motion.angles[f, j, :n]))
    out.append("")
    return "\n".join(out)
