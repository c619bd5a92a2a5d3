"""The compiled kernels (``kernels.c``): built once per machine, loaded with ctypes, run on threads.

Why C and not numba: numba's import and the first load of its cached kernels cost about 0.7 s
of every process (its typing registries, and scipy.linalg for BLAS, load on the first cached
function), more than the whole rest of a one-frame run; a shared library loads in a millisecond.

**Build.** The first import compiles ``kernels.c`` with the system C compiler (``cc``, or
``$CC``) into ``__pycache__/kernels-SOURCE-MACHINE.so`` beside it (or
``$XDG_CACHE_HOME/mocapskin`` when that is not writable), SOURCE a hash of the source, MACHINE
one of the compiler, the flags and the CPU (``-march=native``: a shared filesystem serving other
CPUs gets one library per kind). Compiling takes about a second; ``make setup`` does it ahead.
Concurrent first imports each compile to a private temporary and rename it into place, so any
of them wins whole. A build into ``__pycache__`` removes the builds there of other versions of
the source (another SOURCE), which nothing of this checkout loads again; the shared cache
folder, which other installs may use, is left alone.

**Arithmetic.** Plain IEEE float32/float64: no ``-ffast-math`` and ``-ffp-contract=off`` (no
errno and no trap care, which change no value but let loops with a clamp or a square root
vectorise), so a result does not depend on the vector width, the thread split or where a frame
sits in its chunk (see the C file's header).

**Threads.** Each kernel takes a range (vertices, frames, rows); :func:`parallel` splits the
range over :func:`thread_count` threads (ctypes releases the GIL during a call). The count is
``$MOCAPSKIN_THREADS``, else the CPUs this process may run on; :func:`set_threads` changes it.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import tempfile
import threading

import numpy as np

from skinning.errors import MocapskinError

SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "kernels.c")
#: The package's own build folder (swept of other sources' builds, :func:`_sweep`).
PYCACHE = os.path.join(os.path.dirname(SOURCE), "__pycache__")
FLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-fno-math-errno", "-fno-trapping-math", "-fopenmp-simd",
         "-fPIC", "-shared", "-std=c11")
#: Items (vertices, frames, rows) below which a call stays on one thread.
MIN_SPLIT = 512

_P = ctypes.c_void_p
_I = ctypes.c_int64
_C = ctypes.c_int
#: Argument types of every exported function (pointers are passed as addresses).
SIGNATURES = {
    "lbs": (_C, [_P, _P, _P, _P, _I, _I, _P, _I, _I, _P, _P, _I, _I]),
    "dqbs": (_C, [_P, _P, _P, _P, _I, _I, _P, _I, _I, _P, _P, _C, _I, _I]),
    "cor": (_C, [_P, _P, _P, _P, _P, _I, _I, _P, _I, _I, _P, _P, _C, _I, _I]),
    "frame_bounds": (_C, [_P, _I, _P, _I, _I]),
    "format_rows": (_I, [_P, _I, _P, _I, _C, _P, _I, _I]),
    "amc_scan": (_C, [_P, _I, _P, _P, _I, _P, _P, _P, _P, _P, _P, _P, _P, _P]),
    "cor_pairs": (_C, [_P, _I, _P, _P, _I, _I, _P, _P, _P, _P, _P]),
    "cor_vertex_centres": (_C, [_P, _P, _I, _I, _P, _I, _P, _P, _I, ctypes.c_double, _C, _P, _I, _I]),
}

_lock = threading.Lock()
_library = None
_threads = None
_pool = None


def _cpu_key() -> str:
    """What ``-march=native`` depends on: the CPU's model and feature flags."""
    try:
        with open("/proc/cpuinfo") as handle:
            lines = [line for line in handle.read(1 << 16).splitlines()
                     if line.startswith(("model name", "flags", "vendor_id", "Features", "CPU part"))]
        return "\n".join(dict.fromkeys(lines))
    except OSError:  # pragma: no cover - not Linux
        import platform
        return platform.processor() + platform.machine()


def _compiler() -> list:
    return (os.environ.get("CC") or "cc").split()


def library_path() -> str:
    """Where this machine's build of the kernels lives (built or not)."""
    with open(SOURCE, "rb") as handle:
        source = handle.read()
    source_key = hashlib.sha256(source).hexdigest()[:12]
    machine_key = hashlib.sha256(repr((_compiler(), FLAGS)).encode() + _cpu_key().encode()).hexdigest()[:12]
    folder = PYCACHE
    try:
        os.makedirs(folder, exist_ok=True)
        if not os.access(folder, os.W_OK):
            raise OSError
    except OSError:
        folder = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "mocapskin")
        os.makedirs(folder, exist_ok=True)
    return os.path.join(folder, f"kernels-{source_key}-{machine_key}.so")


def _sweep(path: str) -> None:
    """After building ``path`` in :data:`PYCACHE`: remove the builds there of other versions of
    ``kernels.c`` (another source key, or the single-key names of earlier versions). A process
    that still has one loaded keeps its mapping."""
    import contextlib

    folder, name = os.path.split(path)
    if os.path.abspath(folder) != os.path.abspath(PYCACHE):
        return
    source_key = name[len("kernels-"):].split("-")[0]
    for other in os.listdir(folder):
        if other.startswith("kernels-") and other.endswith(".so") and other != name \
                and other[len("kernels-"):-3].split("-")[0] != source_key:
            with contextlib.suppress(OSError):
                os.unlink(os.path.join(folder, other))


def _remove(path: str) -> None:
    import contextlib

    with contextlib.suppress(FileNotFoundError):
        os.unlink(path)


def _build(path: str) -> None:
    fd, temporary = tempfile.mkstemp(prefix=".kernels.", suffix=".so", dir=os.path.dirname(path))
    os.close(fd)
    command = [*_compiler(), *FLAGS, "-o", temporary, SOURCE, "-lm"]
    try:
        result = subprocess.run(command, capture_output=True, text=True)
    except OSError as error:
        _remove(temporary)
        raise MocapskinError(f"the compiled kernels need a C compiler ({command[0]}: {error.strerror}); "
                             "`make setup` installs gcc") from None
    if result.returncode != 0:
        _remove(temporary)                           # (a failed link may have removed it already)
        detail = (result.stderr.strip().splitlines() or ["no message"])[-1]
        raise MocapskinError(f"compiling {SOURCE} failed: {detail}")
    os.replace(temporary, path)
    _sweep(path)


def library() -> ctypes.CDLL:
    """The kernels' shared library, built first if this machine has none."""
    global _library
    if _library is None:
        with _lock:
            if _library is None:
                path = library_path()
                if not os.path.exists(path):
                    _build(path)
                try:
                    lib = ctypes.CDLL(path)
                except OSError:              # damaged (a full disk, a killed copy): build it again
                    _build(path)
                    try:
                        lib = ctypes.CDLL(path)
                    except OSError as error:
                        raise MocapskinError(f"cannot load the compiled kernels {path}: {error}") from None
                for name, (result, arguments) in SIGNATURES.items():
                    function = getattr(lib, name)
                    function.restype, function.argtypes = result, arguments
                _library = lib
    return _library


def address(array: np.ndarray | None) -> int | None:
    """The data pointer of a C-contiguous array (None for None)."""
    if array is None:
        return None
    if not array.flags.c_contiguous:
        raise MocapskinError("internal: kernel arrays must be C-contiguous")
    return array.ctypes.data


def thread_count() -> int:
    """Threads the kernels use: :func:`set_threads`, else ``$MOCAPSKIN_THREADS``, else the CPUs
    this process may run on."""
    if _threads is not None:
        return _threads
    value = os.environ.get("MOCAPSKIN_THREADS", "").strip()
    if value:
        try:
            return max(1, int(value))
        except ValueError:
            raise MocapskinError(f"MOCAPSKIN_THREADS must be a whole number, got {value!r}") from None
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def set_threads(threads: int | None) -> None:
    """Use ``threads`` kernel threads from now on (None: back to the default)."""
    global _threads
    _threads = None if threads is None else max(1, int(threads))


def _executor():
    global _pool
    if _pool is None:
        from concurrent.futures import ThreadPoolExecutor

        _pool = ThreadPoolExecutor(max_workers=max(1, (os.cpu_count() or 1) * 2), thread_name_prefix="kernel")
    return _pool


def _forget_pool() -> None:          # a forked child has the pool object but not its threads
    global _pool
    _pool = None


os.register_at_fork(after_in_child=_forget_pool)


def parallel(function, n: int, *arguments, align: int = 128, grain: int = MIN_SPLIT) -> None:
    """Call ``function(*arguments, start, stop)`` over [0, n) split into up to :func:`thread_count`
    ranges of at least ``grain`` items (multiples of ``align``), the first on this thread; a
    non-zero result is an allocation failure."""
    if n <= 0:
        return
    parts = min(thread_count(), max(1, n // max(1, grain)))
    step = -(-n // parts)
    step = -(-step // align) * align
    ranges = [(start, min(n, start + step)) for start in range(0, n, step)]
    futures = [_executor().submit(function, *arguments, a, b) for a, b in ranges[1:]]
    codes = [function(*arguments, *ranges[0])] + [future.result() for future in futures]
    if any(codes):
        raise MemoryError("the compiled kernels could not allocate their buffers")
