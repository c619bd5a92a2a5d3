"""Run every benchmark (make bench). Each prints its figures and whether it meets its target."""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import bench_batch  # noqa: E402
import bench_bind  # noqa: E402
import bench_bvh  # noqa: E402
import bench_export  # noqa: E402
import bench_heat  # noqa: E402
import bench_interchange  # noqa: E402
import bench_obj  # noqa: E402
import bench_parse  # noqa: E402
import bench_pass  # noqa: E402
import bench_render  # noqa: E402
import bench_skin  # noqa: E402

if __name__ == "__main__":
    for bench in (bench_parse, bench_bvh, bench_obj, bench_skin, bench_bind, bench_heat, bench_export, bench_pass,
                  bench_render, bench_interchange, bench_batch):
        bench.main([])
        print()
