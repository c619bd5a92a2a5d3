"""BVH (Biovision hierarchy) text -> :class:`Skeleton`, :class:`Motion`, and back.

The grammar, all of it: ``HIERARCHY``; one or several ``ROOT``s; ``JOINT``s and ``End Site``s in
braces; ``OFFSET x y z``; ``CHANNELS n c1 .. cn`` with any subset and order of the six channels
``Xposition Yposition Zposition Xrotation Yrotation Zrotation`` on any joint (position channels
on non-root joints too); ``MOTION``, ``Frames: N``, ``Frame Time: t`` and N lines of numbers.
Spaces or tabs; LF, CRLF, CR, or a mix of them in one file; numbers in any decimal syntax
(``.5``, ``-1.``, ``6.3e-015``). Joint names run to the end of their line (names with spaces
are kept whole).

How a BVH skeleton maps onto the project's bones (:class:`Skeleton`, the ASF model):

* Joint j is a bone starting at the joint; its segment runs to its *main child* (the child
  joint or End Site that continues the chain: the one most in line with j's own offset, or
  with the largest subtree), its rotation channels turn that segment and everything below.
  Other children start ``attach`` away from the segment's end. The root is a point (length 0),
  as in ASF. A joint with neither child nor End Site (some exporters end the head, hands and toes
  so) gets a segment in line with its own offset, :data:`NUB` of its length: a point, it carried
  no skin and left the figure short by its head (the mesh bound 13 % too large). Every joint's
  ``axis`` is the identity: BVH rotations are about the parent's axes.
* Rotation channels listed ``c1 c2 c3`` compose ``R = R(c1) R(c2) R(c3)`` (column vectors: the
  reading of Blender's importer and the CMU BVH releases); they are stored as ``dofs`` in the
  reverse order, the ASF convention.
* Position channels set the joint's translation in its parent, replacing its OFFSET on the
  axes they name (the root's: its world position).
* Several ROOTs: they become children of a point joint ``world`` at the origin, with their
  offsets and channels, so one skeleton drives them all.
* The rest pose is every rotation channel at zero (the OFFSETs): the binding's rest pose.
* Frames are numbered 1..N in file order; ``Frame Time`` gives the frame rate, rounded to the
  nearest usual rate (:data:`skinning.rates.RATES`) when within 0.1 % of it; the exact value is kept in
  :attr:`Motion.frame_time`.

Units: BVH files carry none. ``units`` is ``m``, ``cm``, ``mm``, ``in``, ``asf`` (the CMU ASF
unit, 0.0254 / 0.45 m, which the CMU BVH releases keep) or a number of metres per file unit;
None guesses from the rest skeleton's height (a human is :data:`HUMAN_HEIGHT` metres tall) and
refuses when no unit gives a human. The skeleton and motion come out in metres.

Every malformed input raises :class:`ParseError` naming the file, the line and what was
expected. The motion block is read by numpy's C parser in one call, then checked line by line
(values per line, finite numbers) with array operations.
"""

from __future__ import annotations

import math
import os
import re
import warnings

import numpy as np

from skinning.errors import MocapskinError, ParseError
from skinning.exchange.text import ASCII_TOKEN, PLAIN_NUMBER, check_line_lengths, quote, read_text, token_starts
from skinning.rates import FPS_RANGE, fps_of
from skinning.types import Motion, Skeleton

#: Metres per file unit of the named units.
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "asf": 0.0254 / 0.45}
#: The rest skeleton's height, in metres, that makes a unit guess plausible.
HUMAN_HEIGHT = (1.2, 2.2)
#: A human skeleton's longest chain of bones (a toe tip over the hips and a shoulder to a
#: fingertip) per its standing rest pose's height: 1.43-1.62 on the shared CMU BVH and Mixamo,
#: MotionBuilder, Xsens, Perception Neuron, Rokoko and Bandai-Namco style rigs.
CHAIN_PER_HEIGHT = 1.5
#: Past this ratio of chain to rest height the rest pose is taken to be folded, not standing
#: (LaFAN1's and 100STYLE's bones lie along their joints' own axes: at all angles zero the
#: figure is a heap of about half its height, which read centimetres as inches), and the unit
#: is guessed from the chain over :data:`CHAIN_PER_HEIGHT`.
FOLDED = 2.2
CHANNELS = ("xposition", "yposition", "zposition", "xrotation", "yrotation", "zrotation")
_CHANNEL_NAMES = {"xposition": "Xposition", "yposition": "Yposition", "zposition": "Zposition",
                  "xrotation": "Xrotation", "yrotation": "Yrotation", "zrotation": "Zrotation"}
#: Largest offset or position (file units) accepted: beyond, sums could overflow.
MAX_LENGTH = 1e12
MAX_FRAMES = 100_000_000
#: Deepest nesting of joints accepted (a human has about 10; this bounds the recursion).
MAX_DEPTH = 200
WORLD = "world"
#: A leaf joint without End Site: its segment, as a fraction of its own offset from its parent.
NUB = 0.5


class _Node:
    __slots__ = ("name", "parent", "offset", "channels", "line", "children", "end")

    def __init__(self, name, parent, line):
        self.name, self.parent, self.line = name, parent, line
        self.offset, self.channels, self.children, self.end = None, (), [], []


#: A token of the HIERARCHY: a run of anything but ASCII white space, the motion lines' rule (a
#: no-break space is part of a word, as it is of a value, not a separator).
_WORD = re.compile(r"[^ \t\n\r\f\v]+")


def _tokens(lines: list, first: int, last: int):
    """(token, 1-based line, column) of lines[first:last]."""
    for i in range(first, last):
        for match in _WORD.finditer(lines[i]):
            yield match.group(), i + 1, match.start()


def _number(token: str, source: str, line: int, what: str) -> float:
    try:                                        # (float() reads any script's digits, '１０'; BVH's are ASCII)
        value = float(token) if token.isascii() else None
    except ValueError:
        value = None
    if value is None:
        raise ParseError(source, line, f"expected a number for {what}, got {quote(token)}")
    if not math.isfinite(value) or "_" in token:
        raise ParseError(source, line, f"expected a finite number for {what}, got {quote(token)}")
    return value


def _hierarchy(lines: list, motion_at: int, source: str) -> list:
    """The joints of the HIERARCHY section (lines before ``motion_at``), parents first."""
    stream = _tokens(lines, 0, motion_at)
    token, line, _ = next(stream, (None, motion_at, 0))
    if token is None or token.upper() != "HIERARCHY":
        raise ParseError(source, line, f"expected HIERARCHY, got {quote(token) if token else 'nothing'}")
    nodes: list = []
    found = list(stream)
    pending = [(t, n) for t, n, _ in found]
    columns = [c for _, _, c in found]
    pos = 0

    def take(what):
        nonlocal pos
        if pos >= len(pending):
            raise ParseError(source, motion_at + 1 if motion_at < len(lines) else None,
                             f"expected {what} before MOTION (unbalanced braces?)")
        pos += 1
        return pending[pos - 1]

    def name_after(keyword_line):
        """The rest of the keyword's line up to a '{': the joint's name as written there (spaces
        and tabs inside it kept: 'Bip01  L  Thigh' and 'Bip01 L Thigh' are two joints)."""
        nonlocal pos
        first = pos
        while pos < len(pending) and pending[pos][1] == keyword_line and pending[pos][0] != "{":
            pos += 1
        if pos == first:
            return ""
        return lines[keyword_line - 1][columns[first]:columns[pos - 1] + len(pending[pos - 1][0])]

    def offset(what):
        token, line = take("OFFSET")
        if token.upper() != "OFFSET":
            raise ParseError(source, line, f"expected OFFSET in {what}, got {quote(token)}")
        values = []
        for _ in range(3):
            t, l2 = take("three OFFSET numbers")
            values.append(_number(t, source, l2, f"the OFFSET of {what}"))
        if max(abs(v) for v in values) >= MAX_LENGTH:
            raise ParseError(source, line, f"expected an OFFSET below {MAX_LENGTH:g}")
        return values

    def body(node, depth=0):
        if depth > MAX_DEPTH:
            raise ParseError(source, node.line, f"joints nested more than {MAX_DEPTH} deep")
        token, line = take("{")
        if token != "{":
            raise ParseError(source, line, f"expected '{{' after {quote(node.name)}, got {quote(token)}")
        node.offset = offset(quote(node.name))
        token, line = take("CHANNELS or '}'")
        if token.upper() == "CHANNELS":
            t, l2 = take("a channel count")
            if not (t.isascii() and t.isdigit()) or int(t) > 6:     # not '²', '４'
                raise ParseError(source, l2, f"expected a channel count 0-6, got {quote(t)}")
            channels = []
            for _ in range(int(t)):
                c, l3 = take("a channel name")
                if c.lower() not in CHANNELS:
                    raise ParseError(source, l3, f"unknown channel {quote(c)} (expected one of "
                                                 f"{', '.join(_CHANNEL_NAMES.values())})")
                if c.lower() in channels:
                    raise ParseError(source, l3, f"channel {quote(c)} listed twice for {quote(node.name)}")
                channels.append(c.lower())
            node.channels = tuple(channels)
            token, line = take("JOINT, End Site or '}'")
        while token != "}":
            upper = token.upper()
            if upper == "JOINT":
                name = name_after(line)
                if not name:
                    raise ParseError(source, line, "expected a joint name after JOINT")
                child = _Node(name, node, line)
                nodes.append(child)
                node.children.append(child)
                body(child, depth + 1)
            elif upper == "END":
                site, l2 = take("Site")
                if site.upper() != "SITE":
                    raise ParseError(source, l2, f"expected 'Site' after End, got {quote(site)}")
                t, l3 = take("{")
                if t != "{":
                    raise ParseError(source, l3, f"expected '{{' after End Site, got {quote(t)}")
                node.end.append(offset(f"the End Site of {quote(node.name)}"))
                t, l3 = take("}")
                if t != "}":
                    raise ParseError(source, l3, f"expected '}}' closing the End Site, got {quote(t)}")
            elif upper == "CHANNELS":
                raise ParseError(source, line, f"CHANNELS must follow the OFFSET of {quote(node.name)}")
            else:
                raise ParseError(source, line, f"expected JOINT, End Site or '}}' in {quote(node.name)}, "
                                               f"got {quote(token)}")
            token, line = take("'}'")

    while pos < len(pending):
        token, line = take("ROOT")
        if token.upper() != "ROOT":
            raise ParseError(source, line, f"expected ROOT, got {quote(token)}" if token != "}"
                             else "unbalanced braces: '}' closes nothing")
        name = name_after(line)
        if not name:
            raise ParseError(source, line, "expected a joint name after ROOT")
        root = _Node(name, None, line)
        nodes.append(root)
        body(root)
    if not nodes:
        raise ParseError(source, motion_at, "expected ROOT in HIERARCHY")
    seen = {}
    for node in nodes:
        if node.name in seen:
            raise ParseError(source, node.line, f"joint name {quote(node.name)} repeated (first at line "
                                                f"{seen[node.name]})")
        seen[node.name] = node.line
    return nodes


#: The Frame Time a rig without motion (``Frames: 0``) is read with when its own is out of range
#: (0, as some exporters write): 120 fps, the CMU rate; no frame uses it.
RIG_FRAME_TIME = 1.0 / 120


def _motion_header(lines: list, at: int, source: str, frames_required: bool = True, n_channels: int = 1,
                   fps: float | None = None) -> tuple:
    """(frames, frame time, first data line index) after the MOTION line at index ``at``
    (``Frames: 0`` refused at its line unless not ``frames_required``; its Frame Time is not
    checked against the frame rates, :data:`RIG_FRAME_TIME` where out of range). With ``fps``
    (the user's ``--fps``) the frame time is ``1 / fps`` and the file's, which it replaces, need
    only be a number (a 0 that an exporter wrote is not refused)."""
    header = []
    i = at + 1
    while len(header) < 2 and i < len(lines):
        if lines[i].strip():
            header.append((lines[i], i + 1))
        i += 1
    if len(header) < 2:
        raise ParseError(source, len(lines), "expected 'Frames:' and 'Frame Time:' after MOTION")
    (frames_line, n1), (time_line, n2) = header
    words = frames_line.replace(":", " : ").split()
    if len(words) != 3 or words[0].lower() != "frames" or words[1] != ":":
        raise ParseError(source, n1, f"expected 'Frames: N', got {quote(frames_line.strip())}")
    if not (words[2].isascii() and words[2].isdigit()) or int(words[2]) > MAX_FRAMES:
        raise ParseError(source, n1, f"expected a whole number of frames, got {quote(words[2])}")
    n_frames = int(words[2])
    if n_frames == 0 and frames_required:
        raise ParseError(source, n1, "expected at least one frame (Frames: 0)")
    if n_frames and not n_channels:          # (nothing to count its frames by: 'Frames: 10^8' was 10^8 poses)
        raise ParseError(source, n1, f"Frames: {n_frames}, but no joint of the HIERARCHY has CHANNELS: expected "
                                     "channels to move (or Frames: 0 for a rig without motion)")
    words = time_line.replace(":", " : ").split()
    if len(words) != 4 or [w.lower() for w in words[:3]] != ["frame", "time", ":"]:
        raise ParseError(source, n2, f"expected 'Frame Time: SECONDS', got {quote(time_line.strip())}")
    frame_time = _number(words[3], source, n2, "Frame Time")
    if fps is not None:
        return n_frames, 1.0 / float(fps), i
    if n_frames == 0:                   # a rig: no frame uses its Frame Time (exporters write 0 too)
        usable = 1.0 / FPS_RANGE[1] <= frame_time <= 1.0 / FPS_RANGE[0]
        return n_frames, frame_time if usable else RIG_FRAME_TIME, i
    if not frame_time > 0:
        raise ParseError(source, n2, f"expected a positive Frame Time, got {quote(words[3])} (or give --fps)")
    if not 1.0 / FPS_RANGE[1] <= frame_time <= 1.0 / FPS_RANGE[0]:
        raise ParseError(source, n2, f"expected a Frame Time of {1.0 / FPS_RANGE[1]:g} to {1.0 / FPS_RANGE[0]:g} "
                                     f"seconds, got {quote(words[3])} (or give --fps)")
    return n_frames, frame_time, i


#: Motion lines converted at once: the temporaries take some 25 bytes per character of a block,
#: so memory is the text, its lines and the values, whatever the clip's length.
BLOCK_LINES = 1024


def _values(lines: list, first: int, n_frames: int, n_channels: int, source: str) -> np.ndarray:
    """(n_frames, n_channels) float64 from lines[first:], checked: a count per line, finite values,
    the number of lines; converted :data:`BLOCK_LINES` lines at a time. The first problem in
    this order is reported: a line with another count of values, the number of lines, a value
    that is not a finite plain number."""
    if n_frames == 0:                                       # a rig: nothing may follow
        extra = next((k for k in range(first, len(lines)) if lines[k].strip()), None)
        if extra is not None:
            raise ParseError(source, extra + 1, f"expected no motion lines after 'Frames: 0', got "
                                                f"{quote(lines[extra].strip())}")
        return np.zeros((0, n_channels))
    out = np.empty((min(n_frames, len(lines) - first), n_channels))   # "Frames: 10^8": counted, not allocated
    filled, last_used, suspect_block = 0, None, None
    for at in range(first, len(lines), BLOCK_LINES):
        block = lines[at:at + BLOCK_LINES]
        text = "\n".join(block)
        data = np.frombuffer(text.encode("ascii", "replace"), dtype=np.uint8)
        starts = np.flatnonzero(token_starts(data))                          # first byte of each token
        line_of = np.searchsorted(np.flatnonzero(data == 10), starts)        # line within the block
        counts = np.bincount(line_of, minlength=len(block))
        used = np.flatnonzero(counts)
        wrong = used[counts[used] != n_channels]
        if len(wrong):
            k = int(wrong[0])
            odd = next((c for c in block[k] if c.isspace() and not c.isascii()), None)
            hint = f" (it holds U+{ord(odd):04X}, a space that does not separate values)" if odd else ""
            raise ParseError(source, at + k + 1, f"expected {n_channels} values on a motion line, "
                                                 f"got {int(counts[k])}{hint}")
        if len(used) == 0:
            continue
        last_used = at + int(used[-1])
        if filled + len(used) <= n_frames and suspect_block is None:
            flat = _block_numbers(text, data, starts)
            if flat is None:
                suspect_block = at
            else:
                out[filled:filled + len(used)] = flat.reshape(len(used), n_channels)
        filled += len(used)
    if filled != n_frames:
        where = last_used + 1 if last_used is not None else len(lines)
        raise ParseError(source, where, f"expected {n_frames} motion lines (Frames: {n_frames}), got {filled}")
    if suspect_block is not None:       # find the first bad value the slow way, by the same rules
        for k in range(suspect_block, len(lines)):
            for token in ASCII_TOKEN.findall(lines[k]):
                if not (PLAIN_NUMBER.match(token) and math.isfinite(float(token))):
                    raise ParseError(source, k + 1, f"expected a finite number on a motion line, got {quote(token)}")
        raise ParseError(source, suspect_block + 1, "expected plain finite numbers on the motion lines")
    return out


def _block_numbers(text: str, data: np.ndarray, starts: np.ndarray) -> np.ndarray | None:
    """The numbers of a block of motion lines (``data`` its bytes, ``starts`` its tokens' first
    bytes), or None when a token is not a finite plain number."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:                     # numpy's C parser; it stops (or, in newer numpy, raises) at a bad token
            flat = np.fromstring(text, dtype=np.float64, sep=" ")
        except ValueError:
            return None
    if flat.size != len(starts) or not np.isfinite(flat).all():
        return None
    if np.isin(data[starts], np.frombuffer(b"+-.0123456789", dtype=np.uint8), invert=True).any():
        return None                                          # tokens strtod reads that are not plain numbers
    return flat


def _main_child(node: _Node, subtree: dict):
    """Index into node.children + node.end of the child that continues node's chain."""
    offsets = [np.asarray(c.offset) for c in node.children] + [np.asarray(e) for e in node.end]
    if len(offsets) == 1:
        return 0
    own = np.asarray(node.offset)
    sizes = [subtree[id(c)] for c in node.children] + [0] * len(node.end)
    if node.parent is not None and np.linalg.norm(own) > 0:
        unit = own / np.linalg.norm(own)
        scores = [float(o @ unit / np.linalg.norm(o)) if np.linalg.norm(o) > 0 else -2.0 for o in offsets]
        best = max(scores)
        if best > 0.5:
            return int(np.argmax(scores))
    return int(np.argmax(sizes))


def parse_bvh(text: str, source: str = "<bvh>", units: str | float | None = None,
              frames_required: bool = True, fps: float | None = None) -> tuple:
    """Parse BVH text into a (:class:`Skeleton`, :class:`Motion`) pair, in metres.

    Parameters
    ----------
    units : str, float or None
        The file's length unit: a key of :data:`UNITS`, metres per unit, or None to guess it
        from the rest skeleton's height (see the module docstring).
    frames_required : bool
        Refuse ``Frames: 0`` (True: there is nothing to play); False reads such a file (a rig
        without motion) as a Motion of no frames (``info``).
    fps : float, optional
        The frame rate to play at (``--fps``), in place of the file's Frame Time (which is then
        not checked: exporters write 0 there).
    """
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    if not text.strip():
        raise ParseError(source, None, "empty file: expected a BVH file (HIERARCHY ... MOTION ...)")
    check_line_lengths(text, source)
    nul = text.find("\0")
    if nul >= 0:                             # (no BVH line holds one: it was "expected a MOTION section")
        raise ParseError(source, text.count("\n", 0, nul) + 1, "NUL bytes: expected text (a binary file?)")
    lines = text.split("\n")
    del text                                                 # the lines hold it (memory: long clips)
    motion_at = next((i for i, ln in enumerate(lines) if ln.strip().upper() == "MOTION"), None)
    if motion_at is None:
        last = max(1, len(lines) - (lines[-1] == ""))
        raise ParseError(source, last, "expected a MOTION section after the HIERARCHY")
    nodes = _hierarchy(lines, motion_at, source)
    n_channels = sum(len(n.channels) for n in nodes)
    n_frames, frame_time, first = _motion_header(lines, motion_at, source, frames_required, n_channels, fps)
    values = _values(lines, first, n_frames, n_channels, source)
    if np.abs(values).max(initial=0.0) >= MAX_LENGTH:
        raise ParseError(source, first + 1, f"expected motion values below {MAX_LENGTH:g}")
    return _assemble(nodes, values, frame_time, source, units, first)


def _assemble(nodes: list, values: np.ndarray, frame_time: float, source: str, units, first_line: int) -> tuple:
    roots = [n for n in nodes if n.parent is None]
    if len(roots) > 1:                                 # several ROOTs: children of one point joint
        taken, name = {n.name for n in nodes}, WORLD
        while name in taken:                # joint names stay unique (a file of ROOT world, ROOT world_ ...)
            name += "_"
        world = _Node(name, None, 0)
        world.offset, world.children = [0.0, 0.0, 0.0], roots
        for r in roots:
            r.parent = world
        nodes = [world] + nodes
    order = []                                          # depth first, parents before children

    def visit(node):
        order.append(node)
        for c in node.children:
            visit(c)

    visit(nodes[0])
    subtree: dict = {}
    for node in reversed(order):
        subtree[id(node)] = 1 + sum(subtree[id(c)] for c in node.children)
    index = {id(n): j for j, n in enumerate(order)}
    J, F = len(order), values.shape[0]
    columns, col = {}, 0
    for node in nodes:                                   # channel columns in file order
        columns[id(node)] = list(range(col, col + len(node.channels)))
        col += len(node.channels)

    offsets = np.array([n.offset for n in order], dtype=np.float64)
    segments = np.zeros((J, 3))
    attach = np.zeros((J, 3))
    for j, node in enumerate(order):
        targets = [np.asarray(c.offset, dtype=np.float64) for c in node.children] + \
                  [np.asarray(e, dtype=np.float64) for e in node.end]
        if j == 0:
            continue
        if not targets:                      # a leaf without End Site: a nub in line with its offset
            segments[j] = NUB * offsets[j]
            continue
        segments[j] = targets[_main_child(node, subtree)]
    for j, node in enumerate(order[1:], start=1):
        p = index[id(node.parent)]
        attach[j] = offsets[j] - segments[p]
    scale, note = _units(units, offsets, segments, attach, order, index, source)
    lengths = np.linalg.norm(segments, axis=1)
    directions = np.divide(segments, lengths[:, None], out=np.zeros_like(segments), where=lengths[:, None] > 0)

    translation = np.zeros((F, 3))
    translations = np.zeros((F, J, 3))
    angles = np.zeros((F, J, 3))
    dofs = []
    root_order = ()
    for j, node in enumerate(order):
        cols = columns.get(id(node), [])
        rotations = [(c, k) for c, k in zip(node.channels, cols) if c.endswith("rotation")]
        dofs.append(tuple("r" + c[0] for c, _ in reversed(rotations)))
        for slot, (_, k) in enumerate(reversed(rotations)):
            angles[:, j, slot] = np.radians(values[:, k])
        for c, k in zip(node.channels, cols):
            if c.endswith("position"):
                axis = "xyz".index(c[0])
                if j == 0:
                    translation[:, axis] = (values[:, k] - offsets[0, axis]) * scale
                else:
                    translations[:, j, axis] = (values[:, k] - offsets[j, axis]) * scale
        if j == 0:
            root_order = tuple(("t" if c.endswith("position") else "r") + c[0] for c in node.channels)
    skeleton = Skeleton(
        names=tuple(n.name for n in order),
        parents=np.array([-1] + [index[id(n.parent)] for n in order[1:]], dtype=np.int64),
        directions=directions,
        lengths=lengths * scale,
        axis_angles=np.zeros((J, 3)),
        axis_orders=("XYZ",) * J,
        dofs=tuple(dofs),
        limits=tuple(np.zeros((0, 2)) for _ in range(J)),
        root_order=root_order,
        root_position=offsets[0] * scale,
        length_unit="m",
        length_scale=scale,
        metres_per_unit=1.0,
        angle_unit="deg",
        ids=np.arange(J, dtype=np.int64),
        source=source,
        attach=attach * scale if attach.any() else None,
        unit_note=note,
        channels=tuple(tuple(("t" if c.endswith("position") else "r") + c[0] for c in n.channels) for n in order),
    )
    motion = Motion(frame_numbers=np.arange(1, F + 1, dtype=np.int64), root_translation=translation,
                    angles=angles, fps=fps_of(frame_time),
                    translations=translations if translations.any() else None, frame_time=frame_time)
    return skeleton, motion


def unit_scale(units: str | float) -> tuple:
    """(metres per file unit, its label) of a given ``--units``: a key of :data:`UNITS` or a
    positive number of metres per unit (as text or a number). Raises MocapskinError for anything
    else (the CLI checks the option with it as it reads it)."""
    if isinstance(units, str) and units in UNITS:
        return UNITS[units], units
    try:
        value = float(units)
    except (TypeError, ValueError):
        raise MocapskinError(f"--units must be one of {', '.join(UNITS)} or metres per unit, "
                             f"not {units!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise MocapskinError(f"--units must be a positive number of metres per unit, not {units!r}")
    return value, f"{value:g} m per unit"


def _units(units, offsets, segments, attach, order, index, source) -> tuple:
    """(metres per file unit, how it was chosen)."""
    if units is not None:
        return unit_scale(units)
    height, chain = _rest_extent(offsets, segments, order, index), _longest_chain(offsets, order, index)
    guesses = [(height, "tall")]
    if chain > FOLDED * height:          # folded, not standing: the chain first, the rest pose if it says nothing
        guesses.insert(0, (chain / CHAIN_PER_HEIGHT, "from its longest chain of bones: the rest pose does not stand"))
    for measure, how in guesses:
        for name, k in UNITS.items():
            if HUMAN_HEIGHT[0] <= measure * k <= HUMAN_HEIGHT[1]:
                return k, f"{name} (guessed: {measure * k:.2f} m {how})"
    raise MocapskinError(f"{source}: cannot guess the length unit: the rest skeleton is {height:.4g} units "
                         f"tall, which is no human height ({HUMAN_HEIGHT[0]}-{HUMAN_HEIGHT[1]} m) in any of "
                         f"{', '.join(UNITS)}: give --units")


def _longest_chain(offsets, order, index) -> float:
    """Length (file units) of the skeleton's longest path of bones, end sites included: the
    tree's diameter. The offsets that place several ROOTs under their point joint (line 0: made
    by the reader) are no bones."""
    down = np.zeros(len(order))                 # longest chain from each joint down to a tip
    longest = 0.0
    for j in range(len(order) - 1, -1, -1):
        node = order[j]
        placed = j == 0 and node.line == 0
        branches = [float(np.linalg.norm(e)) for e in node.end]
        branches += [down[index[id(c)]] + (0.0 if placed else float(np.linalg.norm(offsets[index[id(c)]])))
                     for c in node.children]
        branches.sort(reverse=True)
        down[j] = branches[0] if branches else 0.0
        longest = max(longest, branches[0] if placed and branches else sum(branches[:2]))   # (not across figures)
    return longest


def _rest_extent(offsets, segments, order, index) -> float:
    """Largest extent (over X, Y, Z) of the rest pose's joints and end sites, file units."""
    positions = np.zeros((len(order), 3))
    points = []
    for j, node in enumerate(order):
        if j:
            positions[j] = positions[index[id(node.parent)]] + offsets[j]
        else:
            positions[j] = offsets[j]
        points.append(positions[j])
        points.extend(positions[j] + np.asarray(e) for e in node.end)
    points = np.array(points)
    return float((points.max(0) - points.min(0)).max())


def load_bvh(path: str | os.PathLike, units: str | float | None = None, frames_required: bool = True,
             fps: float | None = None) -> tuple:
    """Read and parse a BVH file (see :func:`parse_bvh`)."""
    return parse_bvh(read_text(path), source=str(path), units=units, frames_required=frames_required, fps=fps)


def is_bvh(path: str | os.PathLike) -> bool:
    """True for a ``.bvh`` name or a file whose first word is HIERARCHY."""
    if str(path).lower().endswith(".bvh"):
        return True
    try:
        with open(path, "rb") as fh:
            head = fh.read(64)
    except OSError:
        return False
    return head.lstrip(b"\xef\xbb\xbf \t\r\n").upper().startswith(b"HIERARCHY")


# ------------------------------------------------------------------------------------ writing


def local_rotations(skeleton: Skeleton, world: np.ndarray) -> np.ndarray:
    """(F, J, 3, 3) each joint's rotation relative to its parent and to the rest pose, from world
    transforms (F, J, 4, 4) of :func:`~skinning.kinematics.forward_kinematics`: ``G_j = W_j C_j^T``
    (identity at rest), ``L_j = G_p^T G_j``."""
    G = world[..., :3, :3] @ np.swapaxes(skeleton.axis_matrices, -1, -2)
    L = G.copy()
    p = skeleton.parents
    L[:, 1:] = np.swapaxes(G[:, p[1:]], -1, -2) @ G[:, 1:]
    return L


def euler_zyx(R: np.ndarray) -> np.ndarray:
    """(..., 3) degrees (z, y, x) with ``R = Rz(z) Ry(y) Rx(x)``."""
    y = np.degrees(np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0)))
    z = np.degrees(np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    x = np.degrees(np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    locked = np.hypot(R[..., 0, 0], R[..., 1, 0]) < 1e-9               # gimbal lock: put it all in z
    if locked.any():
        z = np.where(locked, np.degrees(np.arctan2(-R[..., 0, 1], R[..., 1, 1])), z)
        x = np.where(locked, 0.0, x)
    return np.stack([z, y, x], axis=-1)


def rest_offsets(skeleton: Skeleton) -> tuple:
    """(offsets (J, 3), end sites (J, 3)) of the skeleton's rest pose in metres-per-unit of the
    skeleton: each joint's offset from its parent, and each bone's own segment (an End Site for a
    joint without children)."""
    C = skeleton.axis_matrices
    segment = skeleton.directions * skeleton.lengths[:, None]                     # world rest
    attach = skeleton.attach if skeleton.attach is not None else np.zeros((skeleton.n_joints, 3))
    offsets = np.zeros((skeleton.n_joints, 3))
    offsets[0] = skeleton.root_position
    for j in range(1, skeleton.n_joints):
        p = skeleton.parents[j]
        offsets[j] = segment[p] + C[p] @ attach[j]
    return offsets, segment


def moved_joints(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """(J,) bool: the non-root joints the motion translates (position channels), which the
    writer gives six channels; the root always has them."""
    flags = np.zeros(skeleton.n_joints, dtype=bool)
    if motion.translations is not None:
        flags[1:] = np.any(motion.translations[:, 1:] != 0.0, axis=(0, 2))
    return flags


def format_header(skeleton: Skeleton, n_frames: int, frame_time: float, unit: float,
                  moved: np.ndarray) -> str:
    """The HIERARCHY text and MOTION header: the root with six channels, the other joints three,
    six where ``moved`` (:func:`moved_joints`) says the motion translates them. ``unit``: metres
    per written unit; lengths are divided by ``unit / metres_per_unit``. Joints are written in
    index order, which is depth first (children after their parent, a subtree whole)."""
    k = skeleton.metres_per_unit / unit
    offsets, segment = rest_offsets(skeleton)
    children = [[] for _ in range(skeleton.n_joints)]
    depth = [0] * skeleton.n_joints
    for j in range(1, skeleton.n_joints):
        children[skeleton.parents[j]].append(j)
        depth[j] = depth[skeleton.parents[j]] + 1
    if max(depth) > MAX_DEPTH:                 # (a chain of 1,000 ASF bones was a RecursionError)
        raise MocapskinError(f"{skeleton.source}: its joints nest {max(depth)} deep: export bvh writes at most "
                             f"{MAX_DEPTH} levels, as deep as its reader reads")
    out = ["HIERARCHY"]

    def number(v):
        text = f"{v * k:.6f}"
        return "0.000000" if text == "-0.000000" else text

    def emit(j, depth):
        pad = "\t" * depth
        keyword = "ROOT" if j == 0 else "JOINT"
        out.append(f"{pad}{keyword} {skeleton.names[j]}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET {' '.join(number(v) for v in offsets[j])}")
        if j == 0 or moved[j]:
            out.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation")
        else:
            out.append(f"{pad}\tCHANNELS 3 Zrotation Yrotation Xrotation")
        for c in children[j]:
            emit(c, depth + 1)
        if not children[j]:
            out.append(f"{pad}\tEnd Site")
            out.append(f"{pad}\t{{")
            out.append(f"{pad}\t\tOFFSET {' '.join(number(v) for v in segment[j])}")
            out.append(f"{pad}\t}}")
        out.append(f"{pad}}}")

    emit(0, 0)
    out += ["MOTION", f"Frames: {n_frames}", f"Frame Time: {frame_time:.10g}"]
    return "\n".join(out) + "\n"


def format_frames(skeleton: Skeleton, world: np.ndarray, unit: float, moved: np.ndarray) -> bytes:
    """Motion lines of frames with world transforms (F, J, 4, 4) (skeleton world, its units):
    per joint in index order, its position channels (the root's world position; a ``moved``
    joint's, :func:`moved_joints` as given to :func:`format_header`: its position in its parent's
    frame, ``G_p^T (o_j - o_p)`` with ``G_p`` the parent's
    rotation from rest and ``o`` the joints' world positions) and ZYX Euler angles, six
    decimals."""
    from skinning.exchange.text import format_rows

    k = skeleton.metres_per_unit / unit
    G = world[..., :3, :3] @ np.swapaxes(skeleton.axis_matrices, -1, -2)           # F x J x 3 x 3
    euler = euler_zyx(local_rotations(skeleton, world))                        # F x J x 3
    F, J = world.shape[:2]
    columns = [world[:, 0, :3, 3] * k, euler[:, 0]]
    p = skeleton.parents
    for j in range(1, J):
        if moved[j]:
            local = np.einsum("fki,fk->fi", G[:, p[j]], world[:, j, :3, 3] - world[:, p[j], :3, 3])
            columns.append(local * k)
        columns.append(euler[:, j])
    rows = np.concatenate(columns, axis=1)
    if rows.size and not np.abs(rows).max() < MAX_LENGTH:       # (only positions can be: angles are wrapped)
        raise MocapskinError(f"a joint position of {np.abs(rows).max():.3g} in the output's units "
                             f"({unit:g} m each) is too large for BVH's fixed-point motion lines (below "
                             f"{MAX_LENGTH:g}): export bvh with a larger --units")
    return format_rows(rows, prefix=b"", decimals=6)
