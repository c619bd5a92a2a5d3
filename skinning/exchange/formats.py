"""The table of export formats: one entry per format, registered by the format's own module.

Each format module (:data:`BUILTIN`) calls :func:`register` with a :class:`Format`: its name,
whether it writes a directory or a file, one line of help, the tools that open it, and its
writer, a :class:`skinning.sinks.Sink` made by ``writer(name, options)`` from
:class:`ExportOptions`. The CLI's choices and help lines and the README's format table come
from here (:func:`formats`, :func:`markdown_table`), so adding a format is one module and one
registration (and its name in :data:`BUILTIN`, or any import that runs its ``register``).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

#: Modules of the built-in formats, imported by :func:`formats`.
BUILTIN = ("skinning.exchange.obj", "skinning.exchange.ply", "skinning.exchange.pc2", "skinning.exchange.npz",
           "skinning.exchange.bvh", "skinning.exchange.usd", "skinning.exchange.gltf")


@dataclass(frozen=True)
class ExportOptions:
    """An export as the command line asked for it.

    Attributes
    ----------
    path : str
        The directory or file to write.
    pattern : str or None
        File names of per-frame formats (:mod:`skinning.exchange.sequence`).
    resume, force : bool
        Keep complete outputs and write the rest / overwrite.
    normals : bool or None
        Write skinned normals (None: the format's default).
    units : str or None
        Length unit of formats that write a skeleton in units of their own (bvh): a key of
        :data:`skinning.bvh.UNITS` or metres per unit; None: metres.
    skel : bool
        USD: also write a UsdSkel rig (``export usd --skel``).
    """

    path: str
    pattern: str | None = None
    resume: bool = False
    force: bool = False
    normals: bool | None = None
    units: str | None = None
    skel: bool = False


@dataclass(frozen=True)
class Format:
    """One export format.

    Attributes
    ----------
    name : str
        As typed after ``export``.
    target : str
        ``"DIR"`` (a directory of files) or ``"FILE"``.
    summary : str
        One line: what it writes.
    opens_in : str
        Which tools read it.
    writer : callable
        ``writer(name, options: ExportOptions) -> Sink``.
    per_frame : bool
        One file per frame and method (``--pattern`` applies).
    """

    name: str
    target: str
    summary: str
    opens_in: str
    writer: object
    per_frame: bool = False


_TABLE: dict = {}


def register(fmt: Format) -> Format:
    """Add ``fmt`` to the table (a later registration of the same name replaces it)."""
    _TABLE[fmt.name] = fmt
    return fmt


def unregister(name: str) -> None:
    """Remove a format (tests that register one of their own)."""
    _TABLE.pop(name, None)


def formats() -> dict:
    """name -> :class:`Format`: the built-in formats in :data:`BUILTIN` order (whatever order
    their modules were imported in), then the others in the order they were registered."""
    for module in BUILTIN:
        importlib.import_module(module)
    registered = list(_TABLE.values())
    rank = {module: k for k, module in enumerate(BUILTIN)}
    ordered = sorted(registered, key=lambda f: (rank.get(getattr(f.writer, "__module__", ""), len(BUILTIN)),
                                                registered.index(f)))
    return {f.name: f for f in ordered}


def markdown_table() -> str:
    """The README's format table."""
    rows = ["| format | writes | what | opens in |", "|---|---|---|---|"]
    for fmt in formats().values():
        rows.append(f"| `{fmt.name}` | {fmt.target} | {fmt.summary} | {fmt.opens_in} |")
    return "\n".join(rows)


def export_sink(fmt: str, path: str, **options):
    """The sink of ``export FMT PATH`` with the :class:`ExportOptions` keywords ``options`` (a
    batch makes one per clip from them)."""
    return formats()[fmt].writer(fmt, ExportOptions(path=path, **options))
