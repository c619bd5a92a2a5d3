"""Rendered frames to files: lossless PNG stills, MP4 (H.264) and GIF animations.

Images are ``(H, W, 3) uint8`` RGB arrays, as :meth:`skinning.render.Renderer.render_frame`
returns them. A file appears under its final name only complete: PNG goes through
:func:`atomic.atomic_open`, GIF frames are appended to an exclusive temporary renamed when the
last is in; MP4 is written by an ffmpeg process of our own to an exclusive
temporary beside the target (its name carries this process's pid, so that a later
``--force``/``--resume`` removes it only once this process is gone: :func:`sweep_stale`),
renamed on :meth:`VideoWriter.close`, and removed when writing fails.

Memory: no writer holds more than the frame it is given (MP4 frames stream to ffmpeg, GIF
frames are encoded and appended one by one).

Animation formats are chosen by extension, one entry per format in :data:`WRITERS`.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import os
import signal
import struct
import subprocess
import sys
import tempfile
import threading

import numpy as np

from skinning.errors import MocapskinError
from skinning.exchange.atomic import (
    atomic_open,
    create_temporary,
    discard,
    remove,
    removed_on_error,
    replace,
    write_all,
)

#: zlib level of PNG stills: 1 is ~4x faster than Pillow's default 6 on renders and ~15% larger.
PNG_COMPRESS_LEVEL = 1
#: x264 constant rate factor (lower is better; 18 is visually lossless) and speed preset.
H264_CRF = 18
H264_PRESET = "veryfast"

def _rgb(image) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise MocapskinError(f"expected an (H, W, 3) uint8 image, got {image.shape} {image.dtype}")
    return np.ascontiguousarray(image)


def png_bytes(image, compress_level: int = PNG_COMPRESS_LEVEL) -> bytes:
    """The PNG file of ``image`` ((H, W, 3) uint8): lossless, and the same bytes for the same pixels
    (fixed zlib level, no optimisation pass, no timestamp or other metadata chunk)."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(_rgb(image), "RGB").save(buffer, format="PNG", compress_level=compress_level, optimize=False)
    return buffer.getvalue()


def write_png(path: str | os.PathLike, image, compress_level: int = PNG_COMPRESS_LEVEL) -> int:
    """Write ``image`` ((H, W, 3) uint8) as a PNG at ``path`` atomically; returns the bytes written."""
    data = png_bytes(image, compress_level)
    with atomic_open(path, "wb") as handle:
        handle.write(data)
    return len(data)


def even_size(image: np.ndarray) -> np.ndarray:
    """``image`` with its last row / column repeated where its height / width is odd (H.264 in
    4:2:0 needs even sizes; repeating an edge keeps the picture's scale, unlike resizing)."""
    h, w = image.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return image
    return np.pad(image, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def _pdeathsig_preexec():
    """A ``preexec_fn`` that has the kernel SIGKILL the child when the thread that forked it
    ends (Linux ``prctl(PR_SET_PDEATHSIG)``; the main thread's end is the process's), or None
    where there is no prctl: ffmpeg then ends when its stdin closes."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):
        return None
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    prctl.restype = ctypes.c_int
    parent = os.getpid()

    def preexec():                       # in the child, between fork and exec: nothing that allocates
        prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent:       # the parent died before prctl took effect
            os._exit(1)

    return preexec


#: prctl option: the signal a process gets when its parent dies.
PR_SET_PDEATHSIG = 1


def ffmpeg_command(exe: str, width: int, height: int, fps: float, output: str) -> list:
    """The ffmpeg command line of an MP4 written from rgb24 frames on stdin: H.264 (libx264,
    :data:`H264_CRF`, :data:`H264_PRESET`) in yuv420p, the index at the front (faststart)."""
    return [exe, "-hide_banner", "-nostats", "-loglevel", "error", "-y",
            "-f", "rawvideo", "-pix_fmt", "rgb24", "-video_size", f"{width}x{height}", "-framerate", repr(float(fps)),
            "-i", "pipe:0", "-an", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", str(H264_CRF),
            "-preset", H264_PRESET, "-movflags", "+faststart", "-f", "mp4", output]


class _Mp4:
    """H.264 in yuv420p by an ffmpeg process of our own (imageio-ffmpeg brings the binary):
    raw rgb24 frames go down its stdin, nothing is held here (memory flat in the clip length).

    ffmpeg writes a temporary made exclusively beside the target by :func:`atomic.create_temporary`
    (``.NAME.PID.TOKEN.part.mp4``, PID this process: :func:`atomic.sweep_stale` removes it only
    once this process is gone). Started on the main thread (``size`` given to
    :class:`VideoWriter` in the main thread, or the first frame appended there), ffmpeg is
    killed when the tool dies, even of SIGKILL (Linux ``PR_SET_PDEATHSIG``); otherwise it
    ends at the end of its input, when the pipe closes. Its stderr goes to an unnamed
    temporary file and is quoted, its last lines only, when it fails.
    """

    def __init__(self, path: str, fps: float, size=None):
        try:
            import imageio_ffmpeg
        except ImportError:
            raise MocapskinError("MP4 output needs imageio-ffmpeg: run 'make setup' "
                                 "(or pip install 'imageio-ffmpeg>=0.4.9')") from None
        try:
            self.exe = imageio_ffmpeg.get_ffmpeg_exe()
        except RuntimeError as error:
            raise MocapskinError(f"MP4 output needs an ffmpeg binary: {error}") from None
        self.path, self.fps = path, fps
        directory = os.path.dirname(os.path.abspath(path))
        try:
            os.makedirs(directory, exist_ok=True)
        except OSError as error:
            raise MocapskinError(f"{path}: cannot write: {error.strerror or error}") from None
        fd, self.tmp = create_temporary(os.path.join(directory, os.path.basename(path)), suffix=".part.mp4")
        os.close(fd)                     # ffmpeg opens it by name (-y), keeping its permissions
        self.process = None
        self.log = None
        if size is not None:
            self._start(*(int(s) + int(s) % 2 for s in size))

    def _start(self, width: int, height: int) -> None:
        self.size = (height, width)
        self.log = tempfile.TemporaryFile()
        # The parent-death signal follows the thread that forks: from a worker thread (which
        # ends before the writer closes) it would kill ffmpeg mid-file, so it is set only here.
        preexec = _pdeathsig_preexec() if threading.current_thread() is threading.main_thread() else None
        try:
            self.process = subprocess.Popen(ffmpeg_command(self.exe, width, height, self.fps, self.tmp),
                                            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=self.log,
                                            preexec_fn=preexec, close_fds=True,
                                            # not in the terminal's process group: a Ctrl-C stops
                                            # mocapskin, which then ends ffmpeg itself
                                            start_new_session=True)
        except OSError as error:
            raise MocapskinError(f"{self.path}: cannot start ffmpeg ({self.exe}): {error.strerror or error}") from None

    def _failure(self, what: str) -> MocapskinError:
        """ffmpeg's own words (the end of its stderr) on why it stopped."""
        with contextlib.suppress(Exception):
            self.process.wait(timeout=10)
        said = ""
        with contextlib.suppress(Exception):
            self.log.seek(0, os.SEEK_END)
            self.log.seek(max(0, self.log.tell() - 2000))
            said = " ".join(self.log.read().decode("utf-8", "replace").split())[-300:]
        code = self.process.returncode
        status = ("not answering" if code is None else f"exit status {code}" if code >= 0
                  else f"killed by signal {-code}")
        return MocapskinError(f"{self.path}: {what}: ffmpeg stopped ({status}){': ' + said if said else ''}")

    def append(self, image: np.ndarray) -> None:
        image = even_size(image)
        if self.process is None:
            self._start(image.shape[1], image.shape[0])
        elif image.shape[:2] != self.size:
            raise MocapskinError(f"{self.path}: frames are {self.size[1]}x{self.size[0]} (made even), "
                                 f"got {image.shape[1]}x{image.shape[0]}")
        try:
            self.process.stdin.write(memoryview(np.ascontiguousarray(image)).cast("B"))
        except (BrokenPipeError, ValueError):
            raise self._failure("cannot write") from None

    def finish(self, path: str) -> None:
        if self.process is None:
            raise MocapskinError(f"{path}: no frames to write")
        try:
            self.process.stdin.close()
        except BrokenPipeError:
            pass
        if self.process.wait() != 0:
            raise self._failure("cannot encode")
        self.log.close()
        os.replace(self.tmp, path)

    def abort(self) -> None:
        if self.process is not None:
            with contextlib.suppress(Exception):
                self.process.kill()
            with contextlib.suppress(Exception):
                self.process.stdin.close()
            with contextlib.suppress(Exception):
                self.process.wait(timeout=10)
        if self.log is not None:
            with contextlib.suppress(Exception):
                self.log.close()
        remove(self.tmp)


#: The fastest a GIF plays: its delays are whole centiseconds, and players show delays under
#: 2 cs as 10 cs, so frames are kept at least 20 ms.
GIF_MAX_FPS = 50
#: The longest a GIF frame shows: its delay is a 16-bit count of centiseconds.
GIF_MAX_DELAY_CS = 65535


class _Gif:
    """Animated GIF, streamed: each frame is quantised by Pillow to its own 256-colour palette,
    cut to the box where its shown pixels differ from the last frame's (kept: disposal 1),
    encoded alone, and its image block (the palette as the block's local colour table, behind a
    Graphic Control Extension with its delay) is appended to an exclusive temporary as it
    arrives; ``finish`` writes the trailer and renames. Memory holds the last frame as shown,
    whatever the clip's length. Loops forever (NETSCAPE2.0 extension)."""

    def __init__(self, path: str, fps: float, size=None):
        self.path = path
        self.fps = min(float(fps), GIF_MAX_FPS)
        if 100.0 / self.fps > GIF_MAX_DELAY_CS:
            raise MocapskinError(f"{path}: a GIF frame shows at most {GIF_MAX_DELAY_CS / 100:g} s, so at least "
                                 f"{100.0 / GIF_MAX_DELAY_CS:.4g} fps; got {fps:g}")
        self.fd = self.tmp = None
        self.count = 0
        self.previous = None             # (H, W, 3) the last frame as shown: the next one's block is its change

    def delay_cs(self, k: int) -> int:
        """Frame k's delay in whole centiseconds: the rounded end of frame k + 1 less that of frame
        k, so that the running sum keeps to the frame rate (at 40 fps, 2.5 cs a frame: 2, 3, 3, 2
        ... cs, the ends rounded half to even); at least 2 cs (:data:`GIF_MAX_FPS`)."""
        ends = np.round(np.array([k, k + 1]) * 100.0 / self.fps)
        return int(ends[1] - ends[0])

    def _write(self, data: bytes) -> None:
        with removed_on_error(self.tmp, self.path):
            write_all(self.fd, data)

    def append(self, image: np.ndarray) -> None:
        from PIL import Image

        height, width = image.shape[:2]
        if max(width, height) > 65535:
            raise MocapskinError(f"{self.path}: a GIF is at most 65535 pixels wide and high, got {width}x{height}")
        if self.fd is None:
            try:
                os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
            except OSError as error:
                raise MocapskinError(f"{self.path}: cannot write: {error.strerror or error}") from None
            self.fd, self.tmp = create_temporary(self.path)
            self._write(b"GIF89a" + struct.pack("<HHBBB", width, height, 0x70, 0, 0)   # no global table
                        + b"\x21\xff\x0bNETSCAPE2.0\x03\x01\x00\x00\x00")           # loop forever
        frame = Image.fromarray(image, "RGB").quantize(256)
        shown = np.asarray(frame.convert("RGB"))
        left, top = 0, 0
        if self.previous is not None:     # only the box where the shown pixels change, as Pillow does
            changed = np.any(shown != self.previous, axis=2)
            rows, columns = np.flatnonzero(changed.any(axis=1)), np.flatnonzero(changed.any(axis=0))
            left, top = (int(columns[0]), int(rows[0])) if rows.size else (0, 0)
            right, bottom = (int(columns[-1]) + 1, int(rows[-1]) + 1) if rows.size else (1, 1)
            frame = frame.crop((left, top, right, bottom))
        table, flags, data = gif_image_block(frame)
        self._write(b"\x21\xf9\x04" + struct.pack("<BHBB", 1 << 2, self.delay_cs(self.count), 0, 0)  # keep
                    + b"\x2c" + struct.pack("<HHHHB", left, top, frame.width, frame.height, flags) + table + data)
        self.previous = shown            # (only once written: the next box is against what a reader shows)
        self.count += 1

    def finish(self, path: str) -> None:
        if self.fd is None:
            raise MocapskinError(f"{path}: no frames to write")
        self._write(b"\x3b")
        with removed_on_error(self.tmp, self.path):
            fd, self.fd = self.fd, None              # (closed even when close fails: never closed twice)
            os.close(fd)
            replace(self.tmp, self.path)
        self.tmp = None

    def abort(self) -> None:
        if self.fd is not None or self.tmp is not None:
            discard(self.fd, self.tmp)
            self.fd = self.tmp = None


def gif_image_block(image) -> tuple:
    """One palette image (Pillow, mode P) as the parts of a GIF image block: (its colour table,
    the descriptor's flags for a local table of that size (rows in order), the
    LZW minimum code size and data sub-blocks through their terminator). Pillow encodes the
    image alone; its colour table and image data are taken out of that file."""
    buffer = io.BytesIO()
    image.save(buffer, format="GIF", optimize=False, interlace=False)    # (interlaced rows: 15 % larger)
    data = buffer.getvalue()
    if data[:6] not in (b"GIF87a", b"GIF89a"):
        raise MocapskinError("Pillow wrote no GIF")
    packed, at = data[10], 13
    table, size = b"", 0
    if packed & 0x80:
        size = packed & 0x07
        table, at = data[at:at + 3 * (2 << size)], at + 3 * (2 << size)

    def skip_sub_blocks(at):
        while data[at]:
            at += data[at] + 1
        return at + 1

    while data[at] == 0x21:                          # extensions: Pillow's own, not needed
        at = skip_sub_blocks(at + 2)
    if data[at] != 0x2C:
        raise MocapskinError("Pillow's GIF has no image block")
    flags, at = data[at + 9], at + 10
    if flags & 0x80:                                 # a local table of its own wins
        size = flags & 0x07
        table, at = data[at:at + 3 * (2 << size)], at + 3 * (2 << size)
    if not table:
        raise MocapskinError("Pillow's GIF has no colour table")
    return table, 0x80 | (flags & 0x40) | size, data[at:skip_sub_blocks(at + 1)]


#: Animation writers by file extension.
WRITERS = {".mp4": _Mp4, ".gif": _Gif}


class VideoWriter:
    """An animation file written frame by frame: ``.mp4`` (H.264, yuv420p) or ``.gif``.

    Use as a context manager; the file appears under ``path`` when the block ends without an
    exception, and nothing is left behind when it raises.

    Parameters
    ----------
    path : str
        Output file; the extension picks the format (:data:`WRITERS`).
    fps : float
        Frames per second of playback.
    size : (int, int), optional
        (width, height) of every frame. Given, an MP4's ffmpeg starts now, else at the first
        frame; started on the main thread, it dies with the tool even when the tool is killed
        (see :class:`_Mp4`): give the size when frames are appended from a worker thread.
    """

    def __init__(self, path: str | os.PathLike, fps: float, size=None):
        self.path = os.fspath(path)
        extension = os.path.splitext(self.path)[1].lower()
        if extension not in WRITERS:
            raise MocapskinError(f"{self.path}: unknown video format {extension or '(no extension)'}; "
                                 f"expected one of {' '.join(WRITERS)}")
        if not fps > 0:
            raise MocapskinError(f"{self.path}: frames per second must be positive, got {fps}")
        self.fps = float(fps)
        self.frames = 0
        self.size = None if size is None else (int(size[1]), int(size[0]))
        self._format = WRITERS[extension](self.path, self.fps, size)
        self._open = True

    def append(self, image) -> None:
        """Add one frame ((H, W, 3) uint8); every frame must have the first one's size."""
        image = _rgb(image)
        if self.size is None:
            self.size = image.shape[:2]
        elif image.shape[:2] != self.size:
            raise MocapskinError(f"{self.path}: frame {self.frames} is {image.shape[1]}x{image.shape[0]}, "
                                 f"expected {self.size[1]}x{self.size[0]} (the first frame's or the given size)")
        try:
            self._format.append(image)
        except OSError as error:  # ffmpeg died (disk full, killed): its pipe breaks
            raise MocapskinError(f"{self.path}: cannot write: {error.strerror or error}") from None
        self.frames += 1

    def close(self) -> None:
        """Finish the file and give it its final name."""
        if not self._open:
            return
        self._open = False
        if self.frames == 0:
            self._format.abort()
            raise MocapskinError(f"{self.path}: no frames to write")
        try:
            self._format.finish(self.path)
        except MocapskinError:
            self._format.abort()
            raise
        except (OSError, RuntimeError) as error:
            self._format.abort()
            raise MocapskinError(f"{self.path}: cannot write: {error}") from None

    def abort(self) -> None:
        """Stop and remove the partial file."""
        if self._open:
            self._open = False
            self._format.abort()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, kind, error, traceback) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()
