"""What a user's ``taichi-mas run`` of a large grid costs a step, beside the copy bound.

Two numbers per case, both for the whole step as a user runs it:

- the stepping rate: ``taichi-mas run CONFIG --no-render`` twice, in a
  process of its own each, with two run lengths (``time.T``); the
  difference of their stepping times (``run_info.json``'s ``wall_time_s``)
  over the difference of their steps cancels the fixed costs (compile,
  set-up, the first cell update, the last row). It is given in
  node-updates/s (nodes x substeps x steps / s) beside the copy bound: the
  rate of ``stencil.copy_field``, one read and one write of the field, on
  the same grid and precision, in this process: the mean of 50 passes just
  before and just after the two runs, so that it is sustained over a
  similar time under the same load. One substep per pass can at best reach
  it. The machine is shared: each of ``rounds`` rounds takes its own ratio
  (the copy and the two runs side by side), and the median round is kept.
- the per-phase profile: the same config in this process, each phase of a
  step (taichi_mas.step.PHASES) timed with ``ti.sync()`` around it, in ms
  per step: stencil (advance_field), row (record and close_step), reads
  (read), cells (update_cells), control, robots (move).

The cases (``CASES``): ``field_4096``, the paper's config on a 4096^2 grid
with the robots idle (control.mode = uncontrolled, f32: the field's cost
alone); ``large_4096``, configs/large_4096.toml (f64); ``field_1024``, the
first at 1024^2 (what ``taichi-mas bench --quick`` runs). Usage::

    python benchmarks/user_run.py [--case field_4096 large_4096] [--rounds 3] [--out benchmarks/user_run.json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from taichi_mas.benchmarks.stencil_bench import scenario
from taichi_mas.configs import path as config_path

FIELD_ONLY = ["control.mode=uncontrolled", "grid.nx=4096", "grid.ny=4096", "diffusion.k=1e-7"]
# name: (config, --set items, precision, the two run lengths in steps)
CASES = {
    "field_4096": ("paper_icma05.toml", FIELD_ONLY, "f32", (20, 120)),
    "large_4096": ("large_4096.toml", [], "f64", (10, 40)),
    "field_1024": ("paper_icma05.toml", ["control.mode=uncontrolled", "grid.nx=1024", "grid.ny=1024",
                                         "diffusion.k=1e-7"], "f32", (50, 550)),
}
PHASE_GROUPS = {"stencil": ("advance_field",), "row": ("record", "close_step"), "reads": ("read",),
                "cells": ("update_cells",), "control": ("control",), "robots": ("move",)}


def stepping_s(cfg: Path, sets: list[str], precision: str, steps: int, dt: float, arch: str | None) -> float:
    """The stepping time of one `taichi-mas run` of `steps` steps (run_info.json's wall_time_s)."""
    with tempfile.TemporaryDirectory() as od:
        cmd = [sys.executable, "-m", "taichi_mas.cli", "run", str(cfg), "--no-render", "--quiet",
               "--precision", precision, "--out", od, "--set", f"time.T={steps * dt!r}"]
        for s in sets:
            cmd += ["--set", s]
        if arch:
            cmd += ["--arch", arch]
        subprocess.run(cmd, check=True, capture_output=True)
        return json.loads((Path(od) / "run_info.json").read_text())["wall_time_s"]


def copy_bound(n: int, precision: str, passes: int = 50) -> float:
    """node-updates/s of stencil.copy_field on an n x n grid, the mean of `passes` passes."""
    import taichi as ti

    from taichi_mas import runtime, stencil
    from taichi_mas.simulation import Simulation

    runtime.ensure(precision)
    st = Simulation(scenario(n, 1)).st
    stencil.copy_field(st, 0)
    ti.sync()
    t0 = time.perf_counter()
    for k in range(passes):
        stencil.copy_field(st, k % 2)
    ti.sync()
    return n * n * passes / (time.perf_counter() - t0)


def phase_profile(sc, n_steps: int):
    """ms per step of each phase group, a Simulation of sc in this process,
    after one step of warm-up (compile, the first cell update); and the
    Simulation's shape."""
    import taichi as ti

    from taichi_mas.simulation import Simulation
    from taichi_mas.step import PHASES

    sim = Simulation(sc)
    sim.advance(1)
    ti.sync()
    drv = sim.driver
    spent = {p.name: 0.0 for p in PHASES}

    def timed(name, f):
        def call(st, at):
            ti.sync()
            t0 = time.perf_counter()
            f(st, at)
            ti.sync()
            spent[name] += time.perf_counter() - t0
        return call

    for p in PHASES:
        setattr(drv, p.name, timed(p.name, getattr(drv, p.name)))
    t0 = time.perf_counter()
    sim.advance(n_steps)
    ti.sync()
    wall = time.perf_counter() - t0
    out = {g: 1e3 * sum(spent[n] for n in names) / n_steps for g, names in PHASE_GROUPS.items()}
    out["step"] = 1e3 * wall / n_steps
    return out, sim.shape


def measure(case: str, arch: str | None = None, profile_steps: int = 10, rounds: int = 3) -> dict:
    from taichi_mas import config, runtime

    name, sets, precision, (n1, n2) = CASES[case]
    cfg = config_path(name)
    sc = config.load(cfg, sets)
    runtime.ensure(precision, arch)
    nodes = sc.grid.nx * sc.grid.ny
    got = []  # per round: (ratio, s per step, copy bound, the two stepping times)
    for _ in range(rounds):
        before = copy_bound(sc.grid.nx, precision)
        w1 = stepping_s(cfg, sets, precision, n1, sc.time.dt, arch)
        w2 = stepping_s(cfg, sets, precision, n2, sc.time.dt, arch)
        bound = (before + copy_bound(sc.grid.nx, precision)) / 2
        per_step = (w2 - w1) / (n2 - n1)
        got.append((nodes * sc.substeps / per_step / bound, per_step, bound, [w1, w2]))
    ratio, per_step, bound, (w1, w2) = sorted(got)[len(got) // 2]
    rate = nodes * sc.substeps / per_step
    prof, sh = phase_profile(sc, profile_steps)
    return {"case": case, "config": name, "sets": sets, "precision": precision, "nodes": nodes,
            "substeps": sc.substeps, "fuse_substeps": sc.run.fuse_substeps, "n_sensors": sh.n_sensors,
            "n_robots": sh.n_robots, "steps": [n1, n2], "stepping_s": [w1, w2], "s_per_step": per_step,
            "node_updates_per_s": rate, "copy_nodes_per_s": bound, "over_copy": ratio,
            "rounds": [{"over_copy": r, "s_per_step": s, "copy_nodes_per_s": c} for r, s, c, _ in got],
            "profile_ms": prof, "profile_steps": profile_steps,
            "row_and_reads_share": (prof["row"] + prof["reads"]) / prof["step"]}


def line(r: dict) -> str:
    p = r["profile_ms"]
    phases = ", ".join(f"{g} {p[g]:.1f}" for g in PHASE_GROUPS)
    rounds = ", ".join(f"{x['over_copy']:.2f}" for x in r["rounds"])
    return (f"user run {r['case']} ({r['nodes']:,} nodes, {r['precision']}, {r['substeps']} substep(s), "
            f"{r['n_sensors']:,} sensors, {r['n_robots']} robots): {1e3 * r['s_per_step']:.1f} ms/step = "
            f"{r['node_updates_per_s'] / 1e9:.2f} G node-updates/s, copy bound {r['copy_nodes_per_s'] / 1e9:.2f} G: "
            f"{r['over_copy']:.2f}x (median of {len(r['rounds'])} rounds: {rounds}); profile ms/step: {phases} "
            f"of {p['step']:.1f}; row + reads {100 * r['row_and_reads_share']:.0f} %")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", nargs="*", default=["field_4096", "large_4096"], choices=sorted(CASES))
    ap.add_argument("--arch", default=None)
    ap.add_argument("--rounds", type=int, default=3, help="rounds of (copy bound, two runs); the median is kept")
    ap.add_argument("--out", default="benchmarks/user_run.json")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds {args.rounds}: give at least 1 (each round is a copy bound and two runs)")
    rows = []
    for case in args.case:
        print(f"user_run: {case} ...", file=sys.stderr, flush=True)
        rows.append(measure(case, args.arch, rounds=args.rounds))
        print(line(rows[-1]), flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
