"""File formats the export stage writes, one module per format, registered in :data:`WRITERS`.

Every writer takes a path and plain arrays and writes through :func:`atomic.atomic_open`, the
one place that touches the file system: a file appears under its final name only complete.
"""

from __future__ import annotations

from skinning.exchange import npz

#: format name -> writer(path, arrays)
WRITERS = {
    "npz": npz.write_npz,
}

__all__ = ["WRITERS"]
