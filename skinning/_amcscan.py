"""Compiled scanner of AMC frame data (C, :mod:`skinning._native`): bytes -> frame numbers, bone
lines and values.

One pass over the bytes does what the per-line Python loop of :mod:`skinning.asfamc` does, for
any layout (bone lines in any order, blank lines, ``#`` comments). It recognises bone names by a
64-bit FNV-1a hash of their bytes and converts numbers itself: an integer mantissa of at most 15
significant digits (below 2^53, so exact) scaled by an exact power of ten (|exponent| <= 22) in
one correctly rounded operation, so the result equals Python's ``float()``. Anything else (an
unknown word, ``nan``, a longer number, a keyword) makes it give up, and the caller parses the
file the slow way, which also names the line that is wrong.

Both read one syntax: numbers ``[+-](digits[.digits] | .digits)[(e|E)[+-]digits]`` (what the
Python scanner's check of :data:`skinning.exchange.text.NUMBER_CHARS` and ``float()`` accept
together: not ``1_000``, ``inf`` or non-ASCII digits), frame numbers of ASCII digits alone on
their line, words separated by space, tab, vertical tab and form feed, lines ended by LF only
(the caller turns CRLF and CR into LF). ``tests/test_fuzz.py`` checks that where this scanner
reads a file, the Python one reads the same records and values.
"""

from __future__ import annotations

import numpy as np

from skinning._native import address, library

_FNV_OFFSET = 14695981039346656037
_FNV_PRIME = 1099511628211
#: Exact powers of ten (10^0 .. 10^22 are exact in float64).
POW10 = np.array([10.0 ** k for k in range(23)])
#: Longest mantissa converted here: 15 digits stay below 2^53, so int -> float is exact.
MAX_DIGITS = 15


def name_key(name: str) -> int:
    """The scanner's key of a bone name (FNV-1a over its ASCII bytes), as int64."""
    h = _FNV_OFFSET
    for byte in name.encode("ascii"):
        h ^= byte
        h = (h * _FNV_PRIME) & 0xFFFFFFFFFFFFFFFF
    return h - (1 << 64) if h >= 1 << 63 else h


def scan(buf, keys, joints, pow10):
    """Scan AMC body bytes.

    Parameters
    ----------
    buf : (n,) uint8
        The text after the header (starting at the first frame number line).
    keys : (B,) int64 sorted; joints : (B,) int64
        Name keys and their joint indices.
    pow10 : (23,) float64
        :data:`POW10`.

    Returns
    -------
    ok, frame_numbers, frame_lines, rec_joint, rec_frame, rec_line, rec_count, values
        Lines are 0-based within ``buf``; ``ok`` False means: parse this file the slow way.
    """
    buf = np.ascontiguousarray(buf, dtype=np.uint8)
    keys = np.ascontiguousarray(keys, dtype=np.int64)
    joints = np.ascontiguousarray(joints, dtype=np.int64)
    pow10 = np.ascontiguousarray(pow10, dtype=np.float64)
    n = buf.shape[0]
    max_lines = int(np.count_nonzero(buf == 10)) + 1
    records = [np.empty(max_lines, np.int64) for _ in range(6)]
    values = np.empty(n // 2 + 1, np.float64)
    counts = np.zeros(3, np.int64)
    ok = library().amc_scan(address(buf), n, address(keys), address(joints), len(keys), address(pow10),
                            *(address(a) for a in records), address(values), address(counts))
    nf, nr, nv = (int(c) for c in counts)
    frame_numbers, frame_lines, rec_joint, rec_frame, rec_line, rec_count = records
    return (bool(ok), frame_numbers[:nf], frame_lines[:nf], rec_joint[:nr], rec_frame[:nr], rec_line[:nr],
            rec_count[:nr], values[:nv])
