"""Batch over a motion library: the same command line run per clip, on long-lived workers.

The modules, in the order a batch uses them (none imports the kernels or dask at import time, so a
worker can set its kernel threads before the kernels load):

* :mod:`.discovery` -- CLIPS (AMC and BVH files, directories searched recursively) -> :class:`Clip`,
  each AMC with its ASF by CMU naming (``SS_TT.amc`` -> ``SS.asf``) or one given skeleton;
* :mod:`.plan` -- the command line as a picklable :class:`Recipe`; every clip's output names
  (``{stem}``, ``{subject}``), checked for collisions and existing files before any work;
* :mod:`.cache` -- the binding cache: one binding per (skeleton, mesh, bind options), on disk,
  shared by every worker;
* :mod:`.job` -- :func:`run_clip`, the per-clip function every executor runs;
* :mod:`.executors` -- a local process pool and Dask distributed;
* :mod:`.summary` -- the CSV/JSON summary, one row per clip;
* :mod:`.runner` -- :func:`run_batch`, which ties them together.
"""
