"""`taichi-mas bench`: the performance matrix, baselines measured in the same run.

Rows (each a dict in the JSON, a line in the table):
- ``paper``: the paper scenario (31 x 31, 2,500 steps, 4 robots) after
  compile, no rendering or files, against the plain NumPy implementation of
  the same work (taichi_mas.reference); start-up of a fresh and of a warm
  offline cache (subprocesses);
- ``stencil``: node-updates/s of the field update against a NumPy slicing
  stencil and a copy kernel (the bandwidth bound), by grid size, precision
  and substeps per pass (benchmarks/stencil_bench.py);
- ``lloyd``: one Lloyd step (labels + centroids) against cKDTree + bincount
  and a Taichi brute force, by robot count (benchmarks/lloyd_bench.py);
- ``control_step``: a full control step of configs/large_4096.toml, and its
  memory per node;
- ``user_run``: `taichi-mas run` of a large grid as a user runs it, the
  stepping rate from two run lengths beside the copy bound, and the step's
  phases in ms (benchmarks/user_run.py);
- ``batch``: scenario-steps/s of B paper scenarios per launch against the
  same members one by one (benchmarks/batch_bench.py);
- ``fast_math``: the paper run, a stencil pass and a Lloyd step with
  Taichi's fast-math off (the default: the same numbers on every CPU) and on;
- ``memory``: peak RSS of field-only runs against their fields and the
  budget's estimate (benchmarks/memory_bench.py).

Every timing: warm-up (compile) excluded and reported apart, ti.sync()
before the clock stops, the best of a few repeats.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from . import config, drivers, reference, runtime, vulkan
from .benchmarks import batch_bench, lloyd_bench, memory_bench, render_bench, stencil_bench, user_run
from .budget import size_text
from .configs import path as config_path
from .runtime import _has_library, on_gpu
from .simulation import Simulation, batch_shape


def environment() -> dict:
    rt = runtime.current()
    return {"arch": rt.arch, "requested_arch": rt.requested_arch, "device": rt.device,
            "threads": os.cpu_count(), "versions": runtime.versions(), "date": time.strftime("%Y-%m-%d"),
            "machine": platform.machine()}


def measure_paper(repeats: int = 7) -> dict:
    import taichi as ti

    sc = config.load(config_path("paper_icma05.toml"))
    sim = Simulation(sc)
    sim.run()  # compiles
    best = float("inf")
    for _ in range(repeats):
        sim.reset()
        t0 = time.perf_counter()
        sim.run()
        ti.sync()
        best = min(best, time.perf_counter() - t0)
    t0 = time.perf_counter()
    reference.run(sc)
    numpy_s = time.perf_counter() - t0
    return {"row": "paper", "steps": sc.n_steps, "taichi_s": best, "compile_s": sim.compile_time_s,
            "numpy_reference_s": numpy_s, "speedup_vs_numpy": numpy_s / best}


def measure_controller(quick: bool) -> list[dict]:
    """The cost of a Python controller (docs/model.md §14): the paper run and
    a batch of paper members (their noise seeds differ), with the built-in
    law on the fused and the parallel driver and with the same law written
    in Python (taichi_mas.laws.CVT, on the parallel driver, which a
    controller needs); best of two runs each after a compiling one."""
    out = []
    for B in ((1, 16) if quick else (1, 256)):
        keys = ["render.enabled=false", "sensors.noise_std=0.001"] + ([] if B == 1 else ["time.T=1.0"])
        times = {}
        for label, extra, driver in (("builtin_fused", [], "fused"), ("builtin_parallel", [], "parallel"),
                                     ("python_cvt", ["control.controller=taichi_mas.laws:CVT"], None)):
            scs = [config.load(config_path("paper_icma05.toml"), keys + extra + [f"sensors.noise_seed={b}"])
                   for b in range(B)]
            sim = Simulation(scs, engine_name=driver)
            sim.run()
            best = float("inf")
            for _ in range(2):
                sim.reset()
                t0 = time.perf_counter()
                sim.run()
                best = min(best, time.perf_counter() - t0)
            times[label] = best
            steps = scs[0].n_steps
            del sim
        out.append({"row": "controller", "B": B, "steps": steps, **{f"{k}_s": v for k, v in times.items()},
                    "python_over_parallel": times["python_cvt"] / times["builtin_parallel"]})
    return out


def measure_moving_sensors(quick: bool) -> dict:
    """What moving sensors cost on a large grid (docs/model.md §5.1): the
    large_4096 scenario at side^2 nodes, with its sensors (every 4th node) as
    the static layout and as one group drifting along a path, the parallel
    driver, f32 field; per control step over 10 periods (each with one cell
    update and its re-sort of the sensors), after a compiling step."""
    import taichi as ti

    side = 512 if quick else 2048
    keys = ["render.enabled=false", f"grid.nx={side}", f"grid.ny={side}", "robots.t_react=0", "time.T=1.0",
            "run.engine=parallel"]
    if quick:
        keys.append("robots.count=256")
    h = 1.0 / (side - 1)
    last = (side - 1) // 4 * 4 * h  # the last node of a stride-4 row
    n = (side - 1) // 4 + 1
    # back and forth by 3 spacings at 100 spacings a second: 8 legs of 4.2 spacings outlast the 10 timed periods
    # (10.2 spacings at dt = 0.001), so every sensor moves at every timed step
    legs = ", ".join([f"[{3 * h!r}, {3 * h!r}], [0.0, 0.0]"] * 4)
    group = ["sensors.layout=none", f"sensors.groups=[{{nx={n}, ny={n}, x_range=[0.0, {last!r}], "
             f"y_range=[0.0, {last!r}], waypoints=[{legs}], speed={h / 0.01!r}}}]"]
    out = {"row": "moving_sensors", "nodes": side * side}
    for label, extra in (("static", []), ("moving", group)):
        sc = config.load(config_path("large_4096.toml"), keys + extra)
        sim = Simulation(sc)
        sim.advance(1)
        ti.sync()
        steps = 10 * sc.period_steps
        t0 = time.perf_counter()
        sim.advance(steps)
        ti.sync()
        out[f"{label}_s_per_step"] = (time.perf_counter() - t0) / steps
        out["n_sensors"], out["n_robots"], out["period_steps"] = sim.shape.n_sensors, sc.n_robots, sc.period_steps
        del sim
    out["moving_over_static"] = out["moving_s_per_step"] / out["static_s_per_step"]
    return out


def measure_startup(arch: str | None = None) -> dict:
    """Wall time of `taichi-mas run` on the paper config, with an empty and a warm offline cache."""
    exe = [sys.executable, "-m", "taichi_mas.cli", "run", str(config_path("paper_icma05.toml")),
           "--no-render", "--quiet"] + (["--arch", arch] if arch else [])
    out = {}
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as od:
        env = dict(os.environ, TI_OFFLINE_CACHE_FILE_PATH=cache)
        for key in ("cold_s", "warm_s"):
            t0 = time.perf_counter()
            subprocess.run(exe + ["--out", od], env=env, check=True, capture_output=True)
            out[key] = time.perf_counter() - t0
    return {"row": "startup", **out}


def measure_control_step(n_steps: int = 10, config_name: str = "large_4096.toml", precision: str = "f32",
                         fuse_substeps: int = 1) -> dict:
    import taichi as ti

    sc = config.load(config_path(config_name), ["robots.t_react=0", f"run.fuse_substeps={fuse_substeps}"])
    t0 = time.perf_counter()
    sim = Simulation(sc)
    sim.advance(1)  # compile + the first cell update
    warm = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim.advance(n_steps)
    ti.sync()
    per = (time.perf_counter() - t0) / n_steps
    st = sim.st
    nbytes = sum(f.dtype.to_string() in ("f64", "i64") and 8 * int(np.prod(f.shape)) or 4 * int(np.prod(f.shape))
                 for f in vars(st).values() if isinstance(f, ti.Field))
    nodes = sc.grid.nx * sc.grid.ny
    return {"row": "control_step", "config": config_name, "precision": precision, "nodes": nodes,
            "fuse_substeps": fuse_substeps,
            "n_robots": sc.n_robots, "n_sensors": sim.shape.n_sensors, "substeps": sc.substeps,
            "period_steps": sc.period_steps, "s_per_step": per, "warmup_s": warm,
            "bytes_per_node": nbytes / nodes, "field_bytes": nbytes}


def _init(precision: str, arch: str | None, fast_math: bool = False):
    runtime.init(arch, precision, fast_math=fast_math)


def backends(arch: str | None) -> list[str]:
    """The backends of the bench's backend column: the CPU, and every other
    one this machine has (or the CPU and the one asked for by --arch)."""
    if arch not in (None, "cpu"):
        return ["cpu", arch]
    return ["cpu"] + (["vulkan"] if vulkan.devices() else []) + (["cuda"] if _has_library("cuda") else [])


def measure_backends(arch: str | None, quick: bool) -> list[dict]:
    """benchmarks/backend_bench.py on each backend, each in a process of its own."""
    rows = []
    for b in backends(arch):
        with tempfile.TemporaryDirectory() as d:
            out = Path(d) / "rows.json"
            cmd = [sys.executable, "-m", "taichi_mas.benchmarks.backend_bench", "--arch", b, "--out", str(out)]
            r = subprocess.run(cmd + (["--quick"] if quick else []), capture_output=True, text=True)
            if r.returncode:
                rows.append({"row": "backend_error", "backend": b, "kind": "failed",
                             "device": vulkan.device_name() if b == "vulkan" else b,
                             "error": (r.stderr.strip().splitlines() or ["?"])[-1]})
                continue
            rows += json.loads(out.read_text())
    return rows


def measure_parallel_iterations() -> dict:
    """The GPU driver's kernels: threads per top-level loop against the items
    they touch, for the paper (31^2) and configs/large_4096.toml."""
    out = {"row": "parallel_iterations", "shapes": {}}
    for name in ("paper_icma05.toml", "large_4096.toml"):
        sh = batch_shape([config.load(config_path(name))], 1)
        out["shapes"][name] = {k: [{"loop": w, "threads": t, "items": n} for w, t, n in loops]
                               for k, loops in drivers.DRIVERS["gpu"].parallel_extents(sh).items()}
    return out


def measure_fast_math(arch: str | None, quick: bool) -> dict:
    """What strict IEEE arithmetic (fast_math off, the default) costs: the
    paper run, a stencil pass and a Lloyd step with Taichi's fast-math off
    and on, in this run, alternating off, on, off, on (each a fresh Taichi
    runtime, compiled apart) and keeping the best of each."""
    n, side = (1024, 512) if quick else (4096, 2048)
    best: dict = {}
    for fm in (False, True, False, True):
        _init("f64", arch, fast_math=fm)
        got = {"paper_s": measure_paper(repeats=3 if quick else 5)["taichi_s"]}
        _init("f32", arch, fast_math=fm)
        got["stencil_nodes_per_s"] = -stencil_bench.measure_stencil(n, "f32", 1, rounds=3, arch=arch)[
            "fast_nodes_per_s"]
        got["lloyd_s"] = lloyd_bench.measure_lloyd(side, 1024, "f32", arch=arch)["taichi_s"]
        for k, v in got.items():
            key = f"{k}_{'on' if fm else 'off'}"
            best[key] = min(best.get(key, float("inf")), v)
    r = {k: (-v if k.startswith("stencil") else v) for k, v in best.items()}
    r.update({"row": "fast_math", "stencil_n": n, "lloyd_side": side, "lloyd_robots": 1024,
              "paper_off_over_on": r["paper_s_off"] / r["paper_s_on"],
              "stencil_on_over_off": r["stencil_nodes_per_s_on"] / r["stencil_nodes_per_s_off"],
              "lloyd_off_over_on": r["lloyd_s_off"] / r["lloyd_s_on"]})
    return r


def plan(quick: bool, arch: str | None) -> list[tuple[str, object]]:
    """The matrix as (what, measure) steps, in order; measure() returns a row
    or a list of rows and sets up the runtime it needs."""
    steps = []

    def step(what, precision, measure, **kw):
        def go():
            _init(precision, arch, **kw)
            return measure()
        steps.append((what, go))

    step("the paper run", "f64", measure_paper)
    step("start-up, empty and warm cache", "f64", lambda: measure_startup(arch))
    batch_sizes = (1, 16) if quick else (1, 16, 256, 4096)
    if on_gpu():
        # the stencil, Lloyd, control-step, fast-math and memory rows time the
        # CPU drivers' kernels, which do not run on a GPU arch; the backend
        # rows time the GPU driver on this arch and on the CPU side by side
        step("the renderer", "f64", lambda: [{"row": "render", **r} for r in render_bench.measure_render()])
        step("batches", "f64", lambda: [{"row": "batch", **r} for r in batch_bench.measure_batch(batch_sizes, arch=arch)])
        step("the backends", "f64", lambda: measure_backends(arch, quick))
        step("threads per loop", "f64", measure_parallel_iterations)
        return steps
    sizes = (256, 1024) if quick else (256, 1024, 2048, 4096, 8192)
    for prec in ("f32", "f64"):
        for n in sizes:
            if prec == "f64" and (n > 4096 or quick and n < 1024):
                continue
            for n_sub in ((1,) if quick or n < 1024 else (1, 4, 16)):
                step(f"stencil {n}^2 {prec}, {n_sub} substep(s)", prec,
                     lambda n=n, prec=prec, n_sub=n_sub: {"row": "stencil", **stencil_bench.measure_stencil(
                         n, prec, n_sub, rounds=3 if quick else 9, arch=arch)})
    side = 512 if quick else 2048
    # quick: the two ends of its range (each robot count is a new State, whose
    # kernels compile anew: about 5 s each with an empty cache)
    for n_r in ((4, 1024) if quick else (4, 64, 1024, 16384)):
        step(f"Lloyd step, {n_r} robots", "f32",
             lambda n_r=n_r: {"row": "lloyd", **lloyd_bench.measure_lloyd(side, n_r, "f32", arch=arch)})
    # a user's whole run beside the copy bound, and its phases (benchmarks/user_run.py)
    for case in (("field_1024",) if quick else ("field_4096", "large_4096")):
        prec = user_run.CASES[case][2]
        step(f"a user's run, {case}", prec, lambda case=case: {"row": "user_run", **user_run.measure(case, arch)})
    if not quick:
        for fuse in (1, 8):
            step(f"control step of large_4096, {fuse} substep(s) a pass", "f32",
                 lambda fuse=fuse: measure_control_step(fuse_substeps=fuse))
    step("the renderer", "f64", lambda: [{"row": "render", **r} for r in render_bench.measure_render()])
    step("batches", "f64", lambda: [{"row": "batch", **r} for r in batch_bench.measure_batch(batch_sizes, arch=arch)])
    step("a Python controller", "f64", lambda: measure_controller(quick))
    step("moving sensors", "f32", lambda: measure_moving_sensors(quick))
    step("fast math off and on", "f64", lambda: measure_fast_math(arch, quick))
    step("the backends", "f64", lambda: measure_backends(arch, quick))
    step("threads per loop", "f64", measure_parallel_iterations)
    if arch in (None, "cpu"):
        step("memory", "f64", lambda: [{"row": "memory", **r} for r in memory_bench.measure_all(
            (31, 2048) if quick else (31, 2048, 8192))])
    return steps


def run(quick: bool, arch: str | None, log=print, progress=None) -> list[dict]:
    """Every step of plan(); each row to log as it is measured, and before
    each step a progress line (its number of all, what, time so far) to
    progress (default: stderr, where it does not mix with the rows)."""
    if progress is None:
        def progress(text):
            print(text, file=sys.stderr, flush=True)
    _init("f64", arch)
    env = environment()
    cpu_driver = " - Mesa's CPU Vulkan driver: a CPU's speeds, not a GPU's" if vulkan.is_lavapipe(env["device"]) else ""
    log(f"# taichi-mas bench on {env['device']} ({env['arch']}){cpu_driver}, taichi {env['versions']['taichi']}")
    if on_gpu():
        log(f"# on {env['arch']}: the CPU drivers' rows are left out; see the backend rows")
    steps = plan(quick, arch)
    rows = []
    t0 = time.perf_counter()
    for k, (what, measure) in enumerate(steps):
        progress(f"bench: step {k + 1} of {len(steps)}, {what} ({time.perf_counter() - t0:.0f} s so far)")
        got = measure()
        for r in got if isinstance(got, list) else [got]:
            rows.append(r)
            log(line(r))
    progress(f"bench: {len(steps)} steps done in {time.perf_counter() - t0:.0f} s")
    for r in rows:
        r.setdefault("arch", env["arch"])
    return [{"row": "environment", **env}] + rows


def line(r: dict) -> str:
    k = r["row"]
    if k == "paper":
        return (f"paper 31x31, {r['steps']} steps: {1e3 * r['taichi_s']:.2f} ms after compile "
                f"({r['compile_s']:.2f} s compile); NumPy reference {1e3 * r['numpy_reference_s']:.0f} ms "
                f"-> {r['speedup_vs_numpy']:.2g}x")
    if k == "startup":
        return f"start-up of `taichi-mas run` (paper): empty cache {r['cold_s']:.2f} s, warm cache {r['warm_s']:.2f} s"
    if k == "stencil":
        g = lambda key: r.get(key + "_nodes_per_s", float("nan")) / 1e9  # noqa: E731
        # the ratio of the two best rounds printed, and the median of the
        # per-round ratios (each round times every method under the same load)
        blocked = (f"; blocked {g('blocked'):.2f} G = {g('blocked') / g('copy'):.2f}x copy "
                   f"(median per round {r['blocked_vs_copy']:.2f}x)" if r.get("blocked_vs_copy") else "")
        return (f"stencil {r['n']}^2 {r['precision']} {r['n_sub']} substep(s): {g('fast'):.2f} G node-updates/s, "
                f"copy {g('copy'):.2f} G: {g('fast') / g('copy'):.2f}x copy (median per round "
                f"{r['fast_vs_copy']:.2f}x); NumPy {g('numpy'):.3f} G: {g('fast') / g('numpy'):.1f}x{blocked}")
    if k == "lloyd":
        return (f"lloyd {r['n_sensors']} sensors, {r['n_robots']} robots: {1e3 * r['taichi_s']:.1f} ms "
                f"(cKDTree+bincount {1e3 * r['kdtree_s']:.1f} ms -> {r['speedup_vs_kdtree']:.1f}x"
                + (f"; brute force {1e3 * r['brute_s']:.0f} ms" if r.get("brute_s") else "") + ")")
    if k == "control_step":
        return (f"control step of {r['config']} ({r['nodes']} nodes, {r['n_robots']} robots, {r['n_sensors']} "
                f"sensors, {r['substeps']} substeps, fused {r.get('fuse_substeps', 1)} per pass): "
                f"{1e3 * r['s_per_step']:.0f} ms/step; "
                f"{r['bytes_per_node']:.1f} bytes/node")
    if k == "user_run":
        return user_run.line(r)
    if k == "render":
        return (f"render {r['width']}x{r['height']}: {r['draw_ms']:.1f} ms/frame draw, {r['quantise_ms']:.1f} ms "
                f"GIF quantise")
    if k == "fast_math":
        return (f"fast-math off (the default) vs on: paper {1e3 * r['paper_s_off']:.2f} vs {1e3 * r['paper_s_on']:.2f} ms "
                f"({r['paper_off_over_on']:.2f}x the time); stencil {r['stencil_n']}^2 f32 "
                f"{r['stencil_nodes_per_s_off'] / 1e9:.2f} vs {r['stencil_nodes_per_s_on'] / 1e9:.2f} G node-updates/s; "
                f"Lloyd {r['lloyd_side']}^2, {r['lloyd_robots']} robots {1e3 * r['lloyd_s_off']:.1f} vs "
                f"{1e3 * r['lloyd_s_on']:.1f} ms ({r['lloyd_off_over_on']:.2f}x the time)")
    if k == "memory":
        grow = f"; above the {31}^2 run {r['growth_over_fields']:.2f}x the fields' growth" if "growth_over_fields" in r else ""
        return (f"memory, field-only {r['n']}^2 {r['precision']} run: peak RSS {r['peak_rss_bytes'] / 2 ** 20:.0f} MiB, "
                f"fields {size_text(r['field_bytes'])} ({r['peak_over_fields']:.3g}x), budget estimate "
                f"{r['estimate_bytes'] / 2 ** 20:.0f} MiB ({r['peak_over_estimate']:.2f}x){grow}")
    if k.startswith("backend_"):
        where = f"[{r.get('backend')}: {r.get('device')}, {r.get('kind')}]"
        if k == "backend_paper":
            return f"{where} paper, GPU driver: {1e3 * r['s']:.1f} ms"
        if k == "backend_batch":
            return f"{where} batch B={r['B']}, GPU driver: {r['member_steps_per_s']:.3g} member-steps/s"
        if k == "backend_substep":
            return f"{where} field substep {r['n']}^2 {r['precision']}: {r['nodes_per_s'] / 1e9:.3f} G node-updates/s"
        if k == "backend_cells":
            return f"{where} cell update, {r['n_sensors']} sensors, {r['n_robots']} robots: {1e3 * r['s']:.1f} ms"
        if k == "backend_refused":
            return f"{where} {r['what']}: refused here ({r['error']})"
        return f"{where} failed: {r.get('error')}"
    if k == "parallel_iterations":
        parts = []
        for shape, kernels in r["shapes"].items():
            worst = {kn: min(lp["threads"] / max(lp["items"], 1) for lp in loops) for kn, loops in kernels.items()}
            parts.append(f"{shape}: " + ", ".join(f"{kn} {v:.2g}" for kn, v in worst.items()))
        return "parallel iterations per item touched, the least loop of each GPU-driver kernel (>= 1/64 wanted): " \
            + "; ".join(parts)
    if k == "controller":
        return (f"controller, B={r['B']} x {r['steps']} steps of the paper: built-in law {r['builtin_fused_s']:.3f} s "
                f"(fused), {r['builtin_parallel_s']:.3f} s (parallel); the same law in Python (laws.CVT, parallel) "
                f"{r['python_cvt_s']:.3f} s = {r['python_over_parallel']:.2f}x the parallel driver's")
    if k == "moving_sensors":
        return (f"moving sensors, {r['nodes']:,} nodes, {r['n_sensors']:,} sensors, {r['n_robots']} robots, a cell "
                f"update every {r['period_steps']} steps (parallel, f32): static {1e3 * r['static_s_per_step']:.2f} "
                f"ms/step, moving {1e3 * r['moving_s_per_step']:.2f} ms/step = {r['moving_over_static']:.2f}x")
    if k == "batch":
        return (f"batch B={r['B']}: {r['batch_steps_per_s']:.3g} scenario-steps/s vs one by one "
                f"{r['one_by_one_steps_per_s']:.3g} -> {r['speedup']:.1f}x")
    return json.dumps(r)


def main(quick: bool = False, out: Path = Path("benchmarks/results.json"), arch: str | None = None) -> int:
    rows = run(quick, arch, log=lambda text: print(text, flush=True))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=2) + "\n")
    print(f"wrote {out}")
    failed = [r for r in rows if r["row"] == "backend_error"]
    if failed:
        print(f"error: the backend rows of {', '.join(r['backend'] for r in failed)} failed (see above)", file=sys.stderr)
        return 1
    return 0
