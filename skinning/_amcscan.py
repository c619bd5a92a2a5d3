"""Compiled scanner of AMC frame data (numba): bytes -> frame numbers, bone lines and values.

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
from numba import njit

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


@njit(cache=True, nogil=True)
def _space(c):
    return c == 32 or c == 9 or c == 13 or c == 11 or c == 12


@njit(cache=True, nogil=True)
def scan(buf, keys, joints, pow10):
    """Scan AMC body bytes.

    Parameters
    ----------
    buf : (n,) uint8
        The text after the header (starting at the first frame number line).
    keys : (B,) int64 sorted; joints : (B,) int64
        Name keys and their joint indices.

    Returns
    -------
    ok, frame_numbers, frame_lines, rec_joint, rec_frame, rec_line, rec_count, values
        Lines are 0-based within ``buf``; ``ok`` False means: parse this file the slow way.
    """
    n = buf.shape[0]
    max_lines = 1
    for i in range(n):
        if buf[i] == 10:
            max_lines += 1
    frame_numbers = np.empty(max_lines, np.int64)
    frame_lines = np.empty(max_lines, np.int64)
    rec_joint = np.empty(max_lines, np.int64)
    rec_frame = np.empty(max_lines, np.int64)
    rec_line = np.empty(max_lines, np.int64)
    rec_count = np.empty(max_lines, np.int64)
    values = np.empty(n // 2 + 1, np.float64)
    nf = 0
    nr = 0
    nv = 0
    line = 0
    pos = 0
    ok = True
    while pos < n:
        while pos < n and _space(buf[pos]):
            pos += 1
        if pos >= n:
            break
        c = buf[pos]
        if c == 10:
            pos += 1
            line += 1
            continue
        if c == 35:  # '#': comment to the end of the line
            while pos < n and buf[pos] != 10:
                pos += 1
            continue
        start = pos
        while pos < n and not _space(buf[pos]) and buf[pos] != 10 and buf[pos] != 35:
            pos += 1
        digits = True
        for k in range(start, pos):
            if buf[k] < 48 or buf[k] > 57:
                digits = False
                break
        if digits:
            q = pos
            while q < n and _space(buf[q]):
                q += 1
            if (q < n and buf[q] != 10) or pos - start > 18:
                ok = False  # a number that is not alone on its line: let the slow path explain
                break
            value = 0
            for k in range(start, pos):
                value = value * 10 + (buf[k] - 48)
            frame_numbers[nf] = value
            frame_lines[nf] = line
            nf += 1
            pos = q
            continue
        h = np.uint64(14695981039346656037)
        for k in range(start, pos):
            h = (h ^ np.uint64(buf[k])) * np.uint64(1099511628211)
        key = np.int64(h)
        lo, hi = 0, keys.shape[0]
        while lo < hi:
            mid = (lo + hi) // 2
            if keys[mid] < key:
                lo = mid + 1
            else:
                hi = mid
        if lo >= keys.shape[0] or keys[lo] != key or nf == 0:
            ok = False
            break
        rec_joint[nr] = joints[lo]
        rec_frame[nr] = nf - 1
        rec_line[nr] = line
        count = 0
        while True:
            while pos < n and _space(buf[pos]):
                pos += 1
            if pos >= n or buf[pos] == 10 or buf[pos] == 35:
                break
            negative = False
            if buf[pos] == 45 or buf[pos] == 43:
                negative = buf[pos] == 45
                pos += 1
            mantissa = 0
            n_digits = 0
            scale = 0
            seen_digit = False
            while pos < n and 48 <= buf[pos] <= 57:
                if n_digits < 15:
                    mantissa = mantissa * 10 + (buf[pos] - 48)
                    if mantissa:
                        n_digits += 1
                else:
                    ok = False
                seen_digit = True
                pos += 1
            if pos < n and buf[pos] == 46:
                pos += 1
                while pos < n and 48 <= buf[pos] <= 57:
                    if n_digits < 15:
                        mantissa = mantissa * 10 + (buf[pos] - 48)
                        if mantissa:
                            n_digits += 1
                        scale -= 1
                    else:
                        ok = False
                    seen_digit = True
                    pos += 1
            if not seen_digit:
                ok = False
            if pos < n and (buf[pos] == 101 or buf[pos] == 69):
                pos += 1
                esign = 1
                if pos < n and (buf[pos] == 45 or buf[pos] == 43):
                    esign = -1 if buf[pos] == 45 else 1
                    pos += 1
                e = 0
                e_digits = 0
                while pos < n and 48 <= buf[pos] <= 57:
                    if e < 10000:
                        e = e * 10 + (buf[pos] - 48)
                    e_digits += 1
                    pos += 1
                if e_digits == 0:
                    ok = False
                scale += esign * e
            if pos < n and not _space(buf[pos]) and buf[pos] != 10 and buf[pos] != 35:
                ok = False
            if not ok:
                break
            if mantissa == 0:
                x = 0.0
            elif scale >= 0:
                if scale > 22:
                    ok = False
                    break
                x = mantissa * pow10[scale]
            else:
                if -scale > 22:
                    ok = False
                    break
                x = mantissa / pow10[-scale]
            values[nv] = -x if negative else x
            nv += 1
            count += 1
        if not ok:
            break
        rec_count[nr] = count
        nr += 1
    return (ok, frame_numbers[:nf], frame_lines[:nf], rec_joint[:nr], rec_frame[:nr], rec_line[:nr],
            rec_count[:nr], values[:nv])
