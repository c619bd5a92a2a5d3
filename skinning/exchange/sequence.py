"""Where a frame sequence goes on disk: file names, overwrite / resume rules, atomic files.

Names come from a pattern with ``{stem}`` (the motion's name), ``{method}``, ``{frame}`` (the AMC
frame number; format specs allowed, e.g. ``{frame:05d}``) and ``{ext}``; a pattern may name
sub-folders of the output directory (``{method}/{frame:04d}.{ext}``). Every file is written
under a temporary name in the same directory and renamed when complete, so a file that exists
under its final name is complete: ``resume`` skips those, ``force`` overwrites them, and
without either an existing output is an error. Both also delete the temporaries an
interrupted run left behind.
"""

from __future__ import annotations

import os

from skinning.errors import MocapskinError
from skinning.exchange.atomic import write_atomic

DEFAULT_PATTERN = "{stem}_{method}_{frame:05d}.{ext}"


def render_name(pattern: str, **fields) -> str:
    """``pattern.format(**fields)`` with one clear error for a bad pattern."""
    try:
        return pattern.format(**fields)
    except (KeyError, IndexError, ValueError) as error:
        raise MocapskinError(f"bad --pattern {pattern!r}: {error!s} (fields: {', '.join(sorted(fields))})") from None


def check_existing(paths: list, resume: bool, force: bool) -> set:
    """Which of ``paths`` to skip; raises when outputs exist and neither flag allows it."""
    existing = [p for p in paths if os.path.exists(p)]
    if existing and not (resume or force):
        more = f" and {len(existing) - 1} more" if len(existing) > 1 else ""
        raise MocapskinError(f"{existing[0]}{more} already exist: use --force to overwrite, --resume to keep "
                             "complete files and write the rest")
    return set(existing) if resume and not force else set()


def ensure_directory(directory: str) -> None:
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as error:
        raise MocapskinError(f"{directory}: cannot create directory: {error.strerror or error}") from None
    if not os.access(directory, os.W_OK | os.X_OK):
        raise MocapskinError(f"{directory}: directory is not writable")


def remove_stale_temporaries(paths) -> int:
    """Delete the temporaries (``.NAME.PID.part``) an interrupted run left beside ``paths``."""
    by_folder: dict = {}
    for path in paths:
        folder, name = os.path.split(path)
        by_folder.setdefault(folder, set()).add(name)
    removed = 0
    for folder, names in by_folder.items():
        for entry in os.listdir(folder):
            if entry.startswith(".") and entry.endswith(".part"):
                stem = entry[1:-len(".part")].rsplit(".", 1)[0]   # drop the pid
                if stem in names:
                    try:
                        os.unlink(os.path.join(folder, entry))
                        removed += 1
                    except OSError:
                        pass
    return removed


class FrameFiles:
    """One file per (method, frame) in ``directory``.

    Raises MocapskinError when the pattern gives two frames the same name, when the directory
    cannot be written, or when outputs exist without ``resume``/``force``.
    """

    def __init__(self, directory: str, ext: str, stem: str, methods: tuple, frame_numbers, pattern: str | None,
                 resume: bool = False, force: bool = False):
        self.directory = os.fspath(directory)
        pattern = pattern or DEFAULT_PATTERN
        self.names = {}
        seen = {}
        for method in methods:
            for frame in frame_numbers:
                name = render_name(pattern, stem=stem, method=method, frame=int(frame), ext=ext)
                parts = name.replace("\\", "/").split("/")
                if os.path.isabs(name) or ".." in parts or "" in parts:
                    raise MocapskinError(f"--pattern {pattern!r} must give names inside the directory: {name!r}")
                if name in seen:
                    raise MocapskinError(f"--pattern {pattern!r} gives {name!r} to both {seen[name]} and "
                                         f"{method} frame {frame}: add {{frame}} and {{method}}")
                seen[name] = f"{method} frame {frame}"
                self.names[(method, int(frame))] = os.path.join(self.directory, name)
        for folder in sorted({os.path.dirname(p) for p in self.names.values()} | {self.directory}):
            ensure_directory(folder)
        self.skip = check_existing(list(self.names.values()), resume, force)
        if resume or force:
            remove_stale_temporaries(self.names.values())
        self.files = 0
        self.bytes = 0

    def wanted(self, method: str, frame: int) -> bool:
        """False when the file is already complete and being resumed."""
        return self.names[(method, int(frame))] not in self.skip

    def write(self, method: str, frame: int, buffers: list) -> None:
        """Write one file from a list of bytes-like pieces (joined by the kernel, not copied)."""
        self.bytes += write_atomic(self.names[(method, int(frame))], buffers)
        self.files += 1
