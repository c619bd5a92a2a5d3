"""Frame rates: the range a motion may have, and the usual rates a BVH ``Frame Time`` is rounded to
(no numpy: the command line's options use it at import)."""

from __future__ import annotations

#: The frame rates a motion may have (frames per second): from one frame in 1,000 s to 100,000 a
#: second. Outside them the formats' times degenerate (glTF key times all 0, or overflowing
#: JSON; a video rate ffmpeg refuses).
FPS_RANGE = (1e-3, 1e5)
#: Frame rates a ``Frame Time`` is rounded to when it is within 0.1 % of one.
RATES = (24.0, 25.0, 30.0, 48.0, 50.0, 60.0, 72.0, 90.0, 100.0, 120.0, 144.0, 150.0, 180.0, 200.0, 240.0,
         250.0, 300.0, 360.0, 480.0, 500.0, 960.0, 1000.0, 24000 / 1001, 30000 / 1001, 60000 / 1001)


def fps_of(frame_time: float) -> float:
    """Frames per second of a ``Frame Time``: the nearest of :data:`RATES` within 0.1 %, else 1/t."""
    fps = 1.0 / frame_time
    near = min(RATES, key=lambda r: abs(r - fps))
    return near if abs(near - fps) <= 1e-3 * near else fps
