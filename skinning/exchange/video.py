"""Rendered frames to files: lossless PNG stills, MP4 (H.264) and GIF animations.

Images are ``(H, W, 3) uint8`` RGB arrays, as :meth:`skinning.render.Renderer.render_frame`
returns them. A file appears under its final name only complete: PNG and GIF go through
:func:`atomic.atomic_open`; MP4 is written by an ffmpeg process to a temporary name beside the
target and renamed on :meth:`VideoWriter.close`, and removed when writing fails.

Animation formats are chosen by extension, one entry per format in :data:`WRITERS`.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile

import numpy as np

from skinning.errors import MocapskinError
from skinning.exchange.atomic import _umask, atomic_open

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


class _Mp4:
    """H.264 in yuv420p through imageio's ffmpeg plugin (imageio-ffmpeg brings the binary)."""

    def __init__(self, path: str, fps: float):
        try:
            import imageio.v2 as imageio
            import imageio_ffmpeg  # noqa: F401  (the plugin's binary; a clear error when absent)
        except ImportError:
            raise MocapskinError("MP4 output needs imageio-ffmpeg: run 'make setup' "
                                 "(or pip install 'imageio-ffmpeg>=0.4.9')") from None
        directory = os.path.dirname(os.path.abspath(path))
        try:
            os.makedirs(directory, exist_ok=True)
            fd, self.tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".part.mp4",
                                            dir=directory)
            os.close(fd)
        except OSError as error:
            raise MocapskinError(f"{path}: cannot write: {error.strerror or error}") from None
        # macro_block_size=1: imageio would otherwise *resize* frames to multiples of 16; sizes
        # are made even by even_size() instead. quality=None leaves rate control to -crf.
        self.writer = imageio.get_writer(self.tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                         pixelformat="yuv420p", macro_block_size=1, quality=None,
                                         ffmpeg_log_level="error",
                                         output_params=["-crf", str(H264_CRF), "-preset", H264_PRESET,
                                                        "-movflags", "+faststart"])

    def append(self, image: np.ndarray) -> None:
        self.writer.append_data(even_size(image))

    def finish(self, path: str) -> None:
        self.writer.close()
        os.chmod(self.tmp, 0o666 & ~_umask())   # mkstemp made it 0600
        os.replace(self.tmp, path)

    def abort(self) -> None:
        with contextlib.suppress(Exception):
            self.writer.close()
        with contextlib.suppress(OSError):
            os.unlink(self.tmp)


#: The fastest a GIF plays: its delays are whole centiseconds, and players show delays under
#: 2 cs as 10 cs, so frames are kept at least 20 ms.
GIF_MAX_FPS = 50


class _Gif:
    """Animated GIF through Pillow: each frame quantised to its own 256-colour palette as it
    arrives (1 byte a pixel held until close; GIF is for short clips)."""

    def __init__(self, path: str, fps: float):
        self.frames = []
        self.fps = min(float(fps), GIF_MAX_FPS)

    def delays_ms(self, n: int) -> list:
        """Whole-centisecond delays of ``n`` frames whose running sum keeps to the frame rate
        (at 40 fps: 30, 20, 30, 20 ... ms), each at least 20 ms."""
        ends = np.round(np.arange(1, n + 1) * 100.0 / self.fps) * 10
        return np.diff(ends, prepend=0.0).astype(int).tolist()

    def append(self, image: np.ndarray) -> None:
        from PIL import Image

        self.frames.append(Image.fromarray(image, "RGB").quantize(256))

    def finish(self, path: str) -> None:
        if not self.frames:
            raise MocapskinError(f"{path}: no frames to write")
        first, *rest = self.frames
        with atomic_open(path, "wb") as handle:
            first.save(handle, format="GIF", save_all=True, append_images=rest,
                       duration=self.delays_ms(len(self.frames)), loop=0, optimize=False)
        self.frames = []

    def abort(self) -> None:
        self.frames = []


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
    """

    def __init__(self, path: str | os.PathLike, fps: float):
        self.path = os.fspath(path)
        extension = os.path.splitext(self.path)[1].lower()
        if extension not in WRITERS:
            raise MocapskinError(f"{self.path}: unknown video format {extension or '(no extension)'}; "
                                 f"expected one of {' '.join(WRITERS)}")
        if not fps > 0:
            raise MocapskinError(f"{self.path}: frames per second must be positive, got {fps}")
        self.fps = float(fps)
        self.frames = 0
        self.size = None
        self._format = WRITERS[extension](self.path, self.fps)
        self._open = True

    def append(self, image) -> None:
        """Add one frame ((H, W, 3) uint8); every frame must have the first one's size."""
        image = _rgb(image)
        if self.size is None:
            self.size = image.shape[:2]
        elif image.shape[:2] != self.size:
            raise MocapskinError(f"{self.path}: frame {self.frames} is {image.shape[1]}x{image.shape[0]}, "
                                 f"the first was {self.size[1]}x{self.size[0]}")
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
