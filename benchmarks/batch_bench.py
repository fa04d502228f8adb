"""Batched ensembles against the same members run one by one.

    python benchmarks/batch_bench.py [--B 1 16 256 4096] [--arch cpu] [--out benchmarks/batch_results.json]

Members are the paper scenario (configs/paper_icma05.toml) with K_c spread
over [0.5, 1.5) x the calibrated gain, so no two are alike. For each B the
batch runs once to compile (not timed), then ``Simulation(members).run()`` is
timed (best of 3 where B x steps <= REPEAT_STEPS, else once); one by one,
``Simulation(member).run()`` is timed in a loop after one untimed warm-up
(construction, upload and reset included: that is what a loop over members
costs), best of 3 loops. The machine may be shared: the two numbers of a row
are measured back to back, and the ratio is the figure to quote. Throughput is scenario-steps per second
(members x control steps / wall seconds).

Two caps keep a run within a couple of minutes, and both are in the output:
T is shortened so that B x steps stays within ``MEMBER_STEPS`` (B = 4096 runs
T = 1.0 s, 500 steps, instead of 5 s), and at most ``MAX_ONE_BY_ONE``
members are run one by one; their rate stands for all B (every member does
the same work per step).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

from taichi_mas.configs import path as config_path

ROOT = Path(__file__).resolve().parent.parent
PAPER = config_path("paper_icma05.toml")
MEMBER_STEPS = 2_048_000
REPEAT_STEPS = 600_000  # batches up to this many member-steps are timed best of 3
MAX_ONE_BY_ONE = 16
B_LIST = (1, 16, 256, 4096)


def paper_members(B: int, T: float):
    from taichi_mas import config

    base = config.load(PAPER, [f"time.T={T!r}", "render.enabled=false"])
    from dataclasses import replace

    return [replace(base, name=f"{base.name}/{b}",
                    control=replace(base.control, K_c=base.control.K_c * (0.5 + b / B))) for b in range(B)]


def capped_T(B: int, full_T: float = 5.0, dt: float = 0.002, period_steps: int = 50) -> float:
    """The longest T <= full_T, a whole number of control periods, with B x steps <= MEMBER_STEPS."""
    steps = min(round(full_T / dt), MEMBER_STEPS // B)
    steps = max(period_steps, steps - steps % period_steps)
    return round(steps * dt, 9)


def _timed_run(scs) -> float:
    import taichi as ti

    from taichi_mas.simulation import Simulation

    t0 = time.perf_counter()
    Simulation(scs).run()
    ti.sync()
    return time.perf_counter() - t0


def measure_batch(B_list=B_LIST, arch: str | None = None, max_one_by_one: int = MAX_ONE_BY_ONE,
                  quiet: bool = True) -> list[dict]:
    """One dict per B: batch and one-by-one scenario-steps/s and their ratio."""
    import taichi as ti

    from taichi_mas import runtime
    from taichi_mas.simulation import Simulation

    try:
        runtime.current()
    except RuntimeError:
        runtime.init(arch)
    out = []
    for B in B_list:
        T = capped_T(B)
        scs = paper_members(B, T)
        steps = scs[0].n_steps
        warm = Simulation(scs)
        warm.advance(1)  # compiles the step and the copy of rows; not timed
        compile_s = warm.compile_time_s
        reps = max(1, min(3, REPEAT_STEPS // (B * steps)))
        batch_s = min(_timed_run(scs) for _ in range(reps))
        n1 = min(B, max_one_by_one)
        Simulation(scs[0]).advance(1)
        one_s = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for sc in scs[:n1]:
                Simulation(sc).run()
            ti.sync()
            one_s = min(one_s, time.perf_counter() - t0)
        batch_rate = B * steps / batch_s
        one_rate = n1 * steps / one_s
        row = {"B": B, "T": T, "steps": steps, "compile_s": compile_s, "batch_s": batch_s, "batch_repeats": reps,
               "batch_steps_per_s": batch_rate, "one_by_one_members_timed": n1,
               "one_by_one_s_per_member": one_s / n1, "one_by_one_s_scaled": one_s / n1 * B,
               "one_by_one_steps_per_s": one_rate, "speedup": batch_rate / one_rate}
        out.append(row)
        if not quiet:
            print(_line(row), flush=True)
    return out


HEADER = (f"{'B':>5} {'T [s]':>6} {'batch [s]':>10} {'batch steps/s':>14} {'1-by-1 [s]':>11} "
          f"{'(timed)':>8} {'1-by-1 steps/s':>15} {'ratio':>7}")


def _line(r: dict) -> str:
    return (f"{r['B']:>5} {r['T']:>6.2f} {r['batch_s']:>10.3f} {r['batch_steps_per_s']:>14.4g} "
            f"{r['one_by_one_s_scaled']:>11.3f} {r['one_by_one_members_timed']:>8} "
            f"{r['one_by_one_steps_per_s']:>15.4g} {r['speedup']:>7.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--B", type=int, nargs="+", default=list(B_LIST))
    ap.add_argument("--arch", default=None, help="cpu (default), gpu, cuda, vulkan")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "batch_results.json"))
    args = ap.parse_args(argv)
    from taichi_mas import runtime

    rt = runtime.init(args.arch)
    print(f"paper scenario (31 x 31, 841 sensors, 4 robots), {rt.arch} ({rt.device}), {rt.precision}")
    print("one-by-one seconds are for all B members, scaled from the (timed) count")
    print(HEADER, flush=True)
    t0 = time.perf_counter()
    rows = measure_batch(args.B, args.arch, quiet=False)
    meta = {"benchmark": "batch_vs_one_by_one", "scenario": PAPER.name,
            "member_steps_cap": MEMBER_STEPS, "repeat_steps": REPEAT_STEPS, "max_one_by_one": MAX_ONE_BY_ONE, "arch": rt.arch,
            "device": rt.device, "precision": rt.precision, "versions": runtime.versions(),
            "machine": platform.machine(), "total_s": time.perf_counter() - t0, "results": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(meta, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
