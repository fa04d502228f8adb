"""Peak resident memory of field-only runs against the fields and the budget.

Each size runs `taichi-mas run configs/field_4096.toml` (one step, f32, no
render, no snapshots) in a fresh process and reads that process's own peak
RSS (VmHWM). Rows: the fields' bytes (2 time levels x 4 bytes a node),
the budget's estimate (taichi_mas.budget), peak RSS, peak / fields, and the
growth over the smallest size divided by the growth of the fields (how much
more than its fields a larger grid costs).

    python benchmarks/memory_bench.py [--sizes 31 2048 8192]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from taichi_mas.configs import path as config_path

CONFIG = config_path("field_4096.toml")
# VmHWM, the peak RSS of this process's own memory map: getrusage's ru_maxrss
# keeps the high-water mark of the process it was forked from across exec, so
# under `taichi-mas bench` (GBs resident) it reported the parent's peak
CODE = ("import sys; from taichi_mas.cli import main; rc = main(sys.argv[1:]); "
        "print('peak_kib', next(l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM:'))); "
        "sys.exit(rc)")


def measure_memory(n: int, precision: str = "f32") -> dict:
    import tempfile

    from taichi_mas import config
    from taichi_mas.budget import estimate

    items = [f"grid.nx={n}", f"grid.ny={n}", "time.T=1e-6", "render.snapshots=[]"]
    with tempfile.TemporaryDirectory() as out:
        args = [sys.executable, "-c", CODE, "run", str(CONFIG), "--precision", precision, "--no-render",
                "--quiet", "--out", out]
        for it in items:
            args += ["--set", it]
        r = subprocess.run(args, capture_output=True, text=True, check=True)
    peak = int(r.stdout.split("peak_kib")[-1].split()[0]) * 1024
    fields = 2 * n * n * (4 if precision == "f32" else 8)
    b = estimate(config.load(CONFIG, items), precision, render=False)
    return {"n": n, "precision": precision, "field_bytes": fields, "estimate_bytes": b.total, "peak_rss_bytes": peak,
            "peak_over_fields": peak / fields, "peak_over_estimate": peak / b.total}


def measure_all(sizes=(31, 2048, 8192), precision: str = "f32") -> list[dict]:
    rows = [measure_memory(n, precision) for n in sizes]
    base = rows[0]
    for r in rows[1:]:
        r["growth_over_fields"] = (r["peak_rss_bytes"] - base["peak_rss_bytes"]) / (r["field_bytes"] - base["field_bytes"])
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[31, 2048, 8192])
    args = ap.parse_args(argv)
    rows = measure_all(args.sizes)
    for r in rows:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
