"""File formats, one module per format: obj, ply, pc2, npz (and the sequence/atomic helpers).

Every writer goes through :func:`atomic.atomic_open`, the one place that creates output files:
a file appears under its final name only complete. :mod:`skinning.export` dispatches the
export stage to them.
"""
