"""The first advance after construction against the second, per driver.

    python benchmarks/first_step.py [--arch cpu]

A Simulation compiles every kernel of a step when it is built (its warm-up
runs the phases of taichi_mas/step.py at step -1), so the first advance(1)
should cost what the second does, and the compile time it reports should be
the real one. Each case is built in a fresh process (so that no kernel is
compiled yet, other than what Taichi's offline cache holds) and prints, per
driver: compile_time_s, the first and the second advance(1), and their ratio.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

CASES = {
    "paper": [],
    # a non-square grid with two substeps, so that the parallel driver's
    # substep path (several substeps a step) is the one compiled
    "41x23": ["grid.nx=41", "grid.ny=23", "time.substeps=2"],
}

ONE = """
import json, sys, time
from taichi_mas import config, runtime
from taichi_mas.simulation import Simulation
runtime.init(sys.argv[1], "f64")
sc = config.load("configs/paper_icma05.toml", json.loads(sys.argv[3]))
t0 = time.perf_counter(); sim = Simulation(sc, sys.argv[2]); built = time.perf_counter() - t0
t0 = time.perf_counter(); sim.advance(1); first = time.perf_counter() - t0
t0 = time.perf_counter(); sim.advance(1); second = time.perf_counter() - t0
print(json.dumps({"build_s": built, "compile_time_s": sim.compile_time_s, "first_s": first, "second_s": second}))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arch", default="cpu")
    args = ap.parse_args(argv)
    print(f"{'case':8} {'driver':9} {'compile s':>10} {'first ms':>9} {'second ms':>10} {'first/second':>13}")
    for name, sets in CASES.items():
        for driver in ("fused", "parallel", "gpu"):
            out = subprocess.run([sys.executable, "-c", ONE, args.arch, driver, json.dumps(sets)],
                                 capture_output=True, text=True, check=True).stdout
            r = json.loads(out.strip().splitlines()[-1])
            print(f"{name:8} {driver:9} {r['compile_time_s']:10.2f} {1e3 * r['first_s']:9.2f} "
                  f"{1e3 * r['second_s']:10.2f} {r['first_s'] / r['second_s']:13.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
