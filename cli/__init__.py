"""mocapskin's command line: click commands that only parse options and chain library stages."""

import os

# numpy's BLAS (OpenBLAS) starts a thread per core that busy-waits after every call. Every
# matrix here is small (3x3 to 4x4 products, the alignment's covariances, the heat weights'
# sparse solve), so those threads only take CPU from the compiled kernels and from the other
# workers of a batch: measured on 2 cores, one thread saves 0.12 CPU s of a 0.9 s export and
# 0.45 CPU s of a 1.6 s heat bind, and neither run is slower. Set before numpy is imported
# (worker processes inherit it); a user's own setting wins (OpenBLAS reads these three, in turn).
if not any(os.environ.get(name) for name in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")):
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
