"""Write-then-rename: an interrupted write never leaves a truncated file under the final name."""

from __future__ import annotations

import contextlib
import os
import tempfile

from skinning.errors import MocapskinError


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb"):
    """Open a temporary file beside ``path``; on success rename it to ``path``, else delete it.

    The parent directory is created if needed. OS errors (unwritable directory, disk full)
    become :class:`MocapskinError` naming the path.
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(directory, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".part", dir=directory)
    except OSError as error:
        raise MocapskinError(f"{path}: cannot write: {error.strerror or error}") from None
    with _removed_on_error(tmp, path):
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file ordinary permissions
        with os.fdopen(fd, mode) as handle:
            yield handle
        os.replace(tmp, path)


@contextlib.contextmanager
def _removed_on_error(tmp: str, path: str):
    """Delete ``tmp`` if the block fails; OS errors become one MocapskinError naming ``path``."""
    try:
        yield
    except OSError as error:
        _remove(tmp)
        raise MocapskinError(f"{path}: cannot write: {error.strerror or error}") from None
    except BaseException:
        _remove(tmp)
        raise


def _umask() -> int:
    """The process's umask (read without changing it for long)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _remove(tmp: str) -> None:
    with contextlib.suppress(OSError):
        os.unlink(tmp)


def write_atomic(path: str, buffers) -> int:
    """Write ``buffers`` (bytes-like objects) to ``path`` through a temporary file and a rename,
    with one ``writev`` and no copy; the lean path for thousands of per-frame files.

    Returns the bytes written. OS errors become :class:`MocapskinError` naming the path.
    """
    directory, name = os.path.split(path)
    tmp = os.path.join(directory, f".{name}.{os.getpid()}.part")
    with _removed_on_error(tmp, path):
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        try:
            total, want = 0, sum(memoryview(b).nbytes for b in buffers)
            views = [memoryview(b).cast("B") for b in buffers]
            while total < want:                      # writev may write less than asked
                written = os.writev(fd, views)
                total += written
                while views and written >= views[0].nbytes:
                    written -= views[0].nbytes
                    views.pop(0)
                if views and written:
                    views[0] = views[0][written:]
        finally:
            os.close(fd)
        os.replace(tmp, path)
    return total
