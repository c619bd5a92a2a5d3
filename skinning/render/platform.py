"""The one place that imports pyrender / OpenGL: :func:`load_pyrender`.

PyOpenGL picks its platform from ``PYOPENGL_PLATFORM`` when it is first imported, which is why
the variable is set here, just before the import; importing this module costs nothing.

Two known traps of pyrender 0.1.45 are handled here, in one place:

* it pins PyOpenGL==3.1.0, whose OSMesa binding lacks ``OSMesaCreateContextAttribs``; the
  Makefile installs pyrender with ``--no-deps`` and PyOpenGL>=3.1.5, and an older PyOpenGL is
  refused with a message saying so (:func:`check_pyopengl`);
* it uses ``np.infty`` (``Mesh.bounds``), which NumPy 2 removed; the alias is restored when absent.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from skinning.errors import MocapskinError

#: PYOPENGL_PLATFORM values and the Debian package that provides each one's library.
PLATFORMS = {
    "osmesa": "libosmesa6",
    "egl": "libegl1 and a GPU driver's EGL (libnvidia-gl-* for NVIDIA, libegl-mesa0 for Mesa)",
}
#: The shared libraries PyOpenGL loads for each platform (for messages).
LIBRARIES = {"osmesa": "libOSMesa.so", "egl": "libEGL.so / libOpenGL.so"}
#: Oldest PyOpenGL whose OSMesa binding has OSMesaCreateContextAttribs.
MIN_PYOPENGL = (3, 1, 5)


def _version(text: str) -> tuple:
    """'3.1.10' -> (3, 1, 10): compared as numbers, since '3.1.10' < '3.1.5' as strings."""
    parts = []
    for piece in str(text).split("."):
        digits = ""
        for c in piece:
            if not (c.isascii() and c.isdigit()):
                break
            digits += c
        if not digits:
            break
        parts.append(int(digits))
    return tuple(parts)


def check_pyopengl(version: str) -> None:
    """Raise MocapskinError unless PyOpenGL ``version`` is at least :data:`MIN_PYOPENGL`."""
    if _version(version) < MIN_PYOPENGL:
        need = ".".join(map(str, MIN_PYOPENGL))
        raise MocapskinError(f"PyOpenGL {version} is too old for offscreen rendering (its OSMesa binding lacks "
                             f"OSMesaCreateContextAttribs; pyrender 0.1.45 pins 3.1.0): run 'make setup', which "
                             f"installs PyOpenGL>={need} and pyrender with --no-deps")


def no_context_message(gl: str, reason: str) -> str:
    """The one-line message for a GL context that cannot be created."""
    reason = " ".join(str(reason).split())[:200] or "unknown error"
    package = PLATFORMS[gl]
    return (f"cannot create an offscreen OpenGL context (PYOPENGL_PLATFORM={gl}: {reason}); "
            f"install the Debian package {package} (apt-get install {package.split()[0]})")


def load_pyrender(gl: str = "osmesa"):
    """Import pyrender for platform ``gl`` (``"osmesa"`` or ``"egl"``) and return the module.

    Sets ``PYOPENGL_PLATFORM`` first, checks PyOpenGL's version and restores ``np.infty``.
    Raises MocapskinError when PyOpenGL was already imported for another platform in this
    process, is too old, or its GL library cannot be loaded.
    """
    if gl not in PLATFORMS:
        raise MocapskinError(f"unknown GL platform {gl!r} (expected {' or '.join(PLATFORMS)})")
    current = os.environ.get("PYOPENGL_PLATFORM")
    if "OpenGL.platform" in sys.modules and current != gl:
        raise MocapskinError(f"OpenGL is already loaded in this process for platform {current or 'default'}; "
                             f"cannot switch to {gl}")
    os.environ["PYOPENGL_PLATFORM"] = gl
    try:
        import OpenGL
    except ImportError:
        raise MocapskinError("rendering needs PyOpenGL and pyrender: run 'make setup'") from None
    check_pyopengl(OpenGL.__version__)
    # pyrender 0.1.45 uses np.infty (Mesh.bounds), an alias NumPy 2 removed: put it back, only
    # when missing, before pyrender is imported.
    if not hasattr(np, "infty"):
        np.infty = np.inf
    _probe_libraries(gl)
    try:
        import pyrender
    except ModuleNotFoundError as error:
        if (error.name or "").split(".")[0] in ("pyrender", "OpenGL"):
            raise MocapskinError("rendering needs pyrender 0.1.45: run 'make setup'") from None
        raise
    except (ImportError, OSError) as error:  # PyOpenGL could not load the platform's GL library
        raise MocapskinError(no_context_message(gl, reason(error))) from None
    return pyrender


def _probe_libraries(gl: str) -> None:
    """Raise MocapskinError when PyOpenGL cannot load the platform's GL library (it then leaves
    ``PLATFORM.GL`` None, and importing OpenGL.GL fails later with an AttributeError)."""
    try:
        from OpenGL import platform

        libraries = [platform.PLATFORM.GL] + ([platform.PLATFORM.EGL] if gl == "egl" else [])
    except (ImportError, OSError, AttributeError) as error:
        raise MocapskinError(no_context_message(gl, reason(error))) from None
    if any(library is None for library in libraries):
        raise MocapskinError(no_context_message(gl, f"{LIBRARIES[gl]} not found"))


def reason(error: BaseException) -> str:
    """``"Type: message"`` of an exception, for :func:`no_context_message`."""
    text = " ".join(str(a) for a in error.args if a)
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


def _new_offscreen(pyrender, width: int, height: int):
    """A pyrender OffscreenRenderer (one seam, where tests simulate a GL library that fails:
    :class:`Renderer` looks it up on this module at each call)."""
    return pyrender.OffscreenRenderer(width, height)
