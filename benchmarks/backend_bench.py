"""The same rows on every backend this machine has: the GPU driver's work.

    python benchmarks/backend_bench.py --arch vulkan [--quick] [--out FILE]

`taichi-mas bench` runs this once per backend (cpu always; vulkan where a
Vulkan device exists; cuda where libcuda does), each in a process of its
own, and puts the rows side by side. Every row runs the GPU driver
(taichi_mas/drivers/gpu.py), the one that runs on all three, so the column
compares backends and not drivers; on the CPU the fused and parallel
drivers are faster, and have rows of their own in the bench.

Rows: the paper run (31^2, 2,500 steps), a batch of paper members, one
control step's field substep on an n^2 f32 grid (node-updates/s), and the
cell update on n_side^2 sensors with 4 and 1,024 robots. A Vulkan device
that is Mesa's CPU driver (lavapipe) is labelled so: its numbers are a CPU's,
never a GPU's speed. Compile time is excluded (each row runs once first).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from taichi_mas.configs import path as config_path

PAPER = config_path("paper_icma05.toml")


def _sync():
    import taichi as ti

    ti.sync()


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        _sync()
        best = min(best, time.perf_counter() - t0)
    return best


def measure_paper(repeats: int) -> dict:
    from taichi_mas import config
    from taichi_mas.simulation import Simulation

    sim = Simulation(config.load(PAPER, ["render.enabled=false"]), engine_name="gpu")
    sim.run()

    def again():
        sim.reset()
        sim.run()

    return {"row": "backend_paper", "steps": sim.n_total, "s": _best(again, repeats)}


def measure_batch(B: int, repeats: int) -> dict:
    from taichi_mas.simulation import Simulation

    from taichi_mas.benchmarks.batch_bench import capped_T, paper_members

    T = capped_T(B)
    sim = Simulation(paper_members(B, T), engine_name="gpu")
    sim.run()

    def again():
        sim.reset()
        sim.run()

    s = _best(again, repeats)
    return {"row": "backend_batch", "B": B, "T": T, "member_steps_per_s": B * sim.n_total / s}


def measure_substep(n: int, repeats: int) -> dict:
    """node-updates/s of the GPU driver's substep (rows in parallel, then the point sources)."""
    from taichi_mas import config, engine, runtime
    from taichi_mas.simulation import Simulation

    runtime.ensure("f32")
    sc = config.from_dict({"grid": {"nx": n, "ny": n}, "time": {"T": 0.002, "dt": 0.002},
                           "sources": [{"strength": 0.02, "position": [0.5, 0.5]}],
                           "sensors": {"layout": "none"}, "render": {"enabled": False}})
    sim = Simulation(sc, engine_name="gpu")
    st = sim.st
    k = 20

    def passes():
        for m in range(k):
            engine.substep_parallel(st, m % 2, 0.0, 0)

    passes()
    s = _best(passes, repeats)
    runtime.ensure("f64")
    return {"row": "backend_substep", "n": n, "precision": "f32", "nodes_per_s": k * n * n / s}


def measure_cells(n_side: int, n_robots: int, repeats: int) -> dict:
    """One cell update of the GPU driver (labels, the sort by cell, the cell sums) on a sensor per node."""
    import numpy as np

    from taichi_mas import config
    from taichi_mas.simulation import Simulation

    sc = config.from_dict({"grid": {"nx": n_side, "ny": n_side}, "time": {"T": 0.01, "dt": 0.01},
                           "sensors": {"layout": "nodes", "stride": 1},
                           "robots": {"layout": "random", "count": n_robots, "seed": 1},
                           "control": {"period": 0.01}, "render": {"enabled": False}})
    sim = Simulation(sc, engine_name="gpu")
    st, drv = sim.st, sim.driver
    st.ipar.react_step.fill(0)
    st.ipar.period_steps.fill(1)
    drv.warm_up(0)  # compiles, and reads the schedule just set: an update due at every step
    q = sim.sensor_positions
    st.reading.from_numpy(np.exp(-((q[:, 0] - 0.7) ** 2 + (q[:, 1] - 0.35) ** 2) / 0.05)[None])
    at = drv.at_step(0, 0, 0)  # step 0, the field at parity 0, row 0
    drv.update_cells(st, at)
    s = _best(lambda: drv.update_cells(st, at), repeats)
    return {"row": "backend_cells", "n_sensors": len(q), "n_robots": n_robots, "s": s}


def measure(arch: str, quick: bool) -> list[dict]:
    from taichi_mas import runtime, vulkan

    rt = runtime.init(arch, "f64")
    kind = "CPU driver (lavapipe): not a GPU's speed" if vulkan.is_lavapipe(rt.device) else (
        "CPU" if rt.arch in ("x64", "arm64") else "GPU")
    from taichi_mas.config import ConfigError
    from taichi_mas.simulation import SimulationError

    def attempt(what: str, fn, *a):
        """A row, or what refused it (lavapipe's iteration cap, say): one row never takes the others down."""
        try:
            return fn(*a)
        except (SimulationError, ConfigError) as e:
            return {"row": "backend_refused", "what": what, "error": str(e)}

    rows = [attempt("paper", measure_paper, 3 if quick else 5)]
    for B in ((16,) if quick else (16, 256)):
        rows.append(attempt(f"batch B={B}", measure_batch, B, 2))
    for n in ((1024,) if quick else (1024, 4096)):
        rows.append(attempt(f"substep {n}^2", measure_substep, n, 3))
    # a sensor on every node of a 128^2 (and 512^2) grid; 4 robots (cells of 4,096 sensors) or 1,024
    for n_side in ((128,) if quick else (128, 512)):
        for n_r in (4, 1024):
            rows.append(attempt(f"cells {n_side}^2 x {n_r}", measure_cells, n_side, n_r, 3))
    for r in rows:
        r.update(backend=rt.arch, device=rt.device, kind=kind)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="-")
    a = ap.parse_args(argv)
    rows = measure(a.arch, a.quick)
    text = json.dumps(rows, indent=2)
    if a.out == "-":
        print(text)
    else:
        Path(a.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
