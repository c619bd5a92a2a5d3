"""Fast fixed-point text for numeric rows (the OBJ writer's ``v x y z`` lines).

``%``-formatting runs at about 50 MB/s and vectorised numpy formatting at about 140 MB/s; text
is the cost of writing OBJ sequences, so rows are formatted by a compiled loop instead
(:func:`format_rows`), which writes what ``"%.6f"`` writes for every finite value whose
rounding is not a tie within 1e-10 of a digit (then the last digit may differ by one).
"""

from __future__ import annotations

import math
import os

import numpy as np
from numba import njit

from skinning.errors import ParseError

#: Digits after the decimal point.
DECIMALS = 6


@njit(cache=True, nogil=True)
def _format(values, prefix, decimals, out):
    scale = 10.0 ** decimals
    pos = 0
    digits = np.empty(24, dtype=np.uint8)
    n_rows, n_cols = values.shape
    for i in range(n_rows):
        for c in range(prefix.shape[0]):
            out[pos] = prefix[c]
            pos += 1
        for j in range(n_cols):
            if j:
                out[pos] = 32  # ' '
                pos += 1
            x = values[i, j]
            q = np.int64(np.rint(abs(x) * scale))
            if math.copysign(1.0, x) < 0:  # like printf, also for -0.0 and what rounds to zero
                out[pos] = 45  # '-'
                pos += 1
            n = 0
            while q > 0 or n <= decimals:
                digits[n] = 48 + q % 10
                q //= 10
                n += 1
            for k in range(n - 1, -1, -1):
                out[pos] = digits[k]
                pos += 1
                if k == decimals and decimals > 0:
                    out[pos] = 46  # '.'
                    pos += 1
        out[pos] = 10  # '\n'
        pos += 1
    return pos


def format_rows(values: np.ndarray, prefix: bytes = b"v ", decimals: int = DECIMALS) -> bytes:
    """``prefix`` + the row's values in fixed point + newline, for each row of (n, k) ``values``.

    Values must be finite and below 1e12 in magnitude (checked by the callers' writers).
    """
    values = np.ascontiguousarray(values, dtype=np.float64)
    if values.ndim != 2:
        raise ValueError(f"expected (n, k) values, got shape {values.shape}")
    if values.size and np.abs(values).max() >= 1e12:
        raise ValueError("values of 1e12 or more do not fit the fixed-point formatter")
    n, k = values.shape
    out = np.empty(n * (len(prefix) + k * (decimals + 16) + 1), dtype=np.uint8)
    size = _format(values, np.frombuffer(prefix, dtype=np.uint8), decimals, out)
    return out[:size].tobytes()


def read_text(path: str | os.PathLike) -> str:
    """Read a text file with universal newlines; a missing or unreadable file is a ParseError."""
    try:
        with open(path, encoding="utf-8", errors="replace", newline=None) as fh:
            return fh.read()
    except OSError as error:
        raise ParseError(str(path), None, f"cannot read file: {error.strerror or error}") from None
