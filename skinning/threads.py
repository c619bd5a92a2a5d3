"""Overlap of computing and writing: a one-thread queue behind the caller (:class:`Behind`) and
an iterator computed one item ahead (:func:`prefetch`). Both rely on the heavy work (compiled
kernels, zlib, file and pipe writes) releasing the GIL."""

from __future__ import annotations

from collections.abc import Iterator


class Behind:
    """Run calls one after another on a worker thread, at most ``depth`` waiting, so that writing
    frame k (PNG compression, a pipe to ffmpeg: both release the GIL) overlaps rendering frame
    k + 1. An error in a call is raised again by the next :meth:`submit` or :meth:`drain`
    (calls already queued behind it may still run: at most ``depth``). Use as a context
    manager: leaving it drains what is pending (after an error: cancels what has not started)."""

    def __init__(self, depth: int = 2):
        from collections import deque
        from concurrent.futures import ThreadPoolExecutor

        self._pool = ThreadPoolExecutor(max_workers=1)
        self._pending = deque()
        self._depth = depth

    def submit(self, fn, *args) -> None:
        self._pending.append(self._pool.submit(fn, *args))
        while len(self._pending) > self._depth:
            self._pending.popleft().result()

    def drain(self) -> None:
        while self._pending:
            self._pending.popleft().result()

    def __enter__(self):
        return self

    def __exit__(self, kind, error, trace):
        try:
            if kind is None:
                self.drain()
        finally:                      # after an error: calls not started are cancelled
            self._pool.shutdown(wait=True, cancel_futures=kind is not None)
        return False


def prefetch(iterator: Iterator) -> Iterator:
    """Iterate while computing the next item in a background thread (the compiled kernels and
    file writes release the GIL, so skinning chunk k+1 overlaps writing chunk k). At most one
    item is computed ahead, which the two buffers of :func:`skin_stream` allow."""
    from concurrent.futures import ThreadPoolExecutor

    done = object()
    with ThreadPoolExecutor(max_workers=1) as pool:
        future = pool.submit(next, iterator, done)
        while True:
            item = future.result()
            if item is done:
                return
            future = pool.submit(next, iterator, done)
            yield item
