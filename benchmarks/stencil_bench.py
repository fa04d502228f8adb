"""Node-updates/s of the field update, side by side in one run:

- numpy:   a NumPy slicing stencil, interior only (what a NumPy user writes);
- copy:    ``stencil.copy_field``, read one field and write one: the
           STREAM-like bandwidth bound of one substep per pass;
- npcopy:  ``np.copyto`` of the same bytes (glibc memcpy, streaming stores:
           no read-for-ownership of the destination, so above ``copy``);
- plain:   the reference, a loop of ``engine.substep_parallel``;
- fast:    ``stencil.advance_field`` with one substep per pass, summing each
           row's mass as a step's first pass does (``mass=True``);
- blocked: ``stencil.advance_blocked``, up to 16 substeps fused per pass
           (temporal blocking), for n_sub > 1.

An n x n grid with two point sources, Dirichlet x0 and Robin elsewhere, one
member. A method's rate is nodes * substeps / seconds (the copy is repeated
once per substep, so that every method runs about as long). Warm-up
(compilation) is timed apart; the methods run interleaved, round by round,
``ti.sync()`` before the clock stops. The machine may be shared: a ratio is
taken within each round (same load) and the median over rounds reported;
the rates are the best round. ``*_cores_busy`` (CPU
seconds per wall second) shows how many cores a method actually got.
Usage::

    python benchmarks/stencil_bench.py [--sizes 1024 4096] [--out benchmarks/stencil.json]
"""

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

MATRIX = [(1024, "f32", (1, 4, 16)), (4096, "f32", (1, 4, 16)), (4096, "f64", (1, 16))]


def _runtime(precision: str, arch: str | None):
    from taichi_mas import runtime

    return runtime.ensure(precision, arch)


def scenario(n: int, n_sub: int):
    """n x n nodes on the unit square, k such that k dt_s (2/h^2) = 0.4 (stable)."""
    from taichi_mas import config

    h = 1.0 / (n - 1)
    dt = 1e-3
    k = 0.4 * n_sub * h * h / (2 * dt)
    return config.from_dict({
        "name": f"stencil_{n}",
        "grid": {"nx": n, "ny": n},
        "time": {"T": dt, "dt": dt, "substeps": n_sub},
        "diffusion": {"k": k},
        "boundary": {"x0": {"type": "dirichlet", "C": 0.1}, "y1": {"type": "robin", "C1": 0.2, "C2": -0.3}},
        "initial": {"type": "gaussian", "amplitude": 1.0, "center": [0.4, 0.5], "sigma": 0.2},
        "sources": [{"strength": 1.0, "position": [0.31, 0.42]},
                    {"strength": 0.5, "profile": "exp", "position": [0.7, 0.61]}],
        "sensors": {"layout": "none"},
        "run": {"engine": "parallel"},
    })


def numpy_substep(a, out, cx, cy):
    """One explicit 5-point substep of the interior, NumPy slicing."""
    c = a[1:-1, 1:-1]
    out[1:-1, 1:-1] = c + cx * (a[:-2, 1:-1] + a[2:, 1:-1] - 2 * c) + cy * (a[1:-1, :-2] + a[1:-1, 2:] - 2 * c)


def measure_stencil(n: int, precision: str = "f32", n_sub: int = 1, rounds: int = 9,
                    arch: str | None = None) -> dict:
    """Rates in node-updates/s (best and median round) of every method, and
    the ratios the issue asks for, each the median over rounds of the ratio
    within a round: fast/copy, fast/numpy, blocked/copy (the factor above the
    one-pass bound)."""
    import taichi as ti

    from taichi_mas import engine, runtime, stencil
    from taichi_mas.simulation import Simulation

    rt = _runtime(precision, arch)
    sc = scenario(n, n_sub)
    t0 = time.perf_counter()
    sim = Simulation(sc)
    setup_s = time.perf_counter() - t0
    st = sim.st
    dt_s = sc.time.dt / n_sub
    dtype = np.float32 if precision == "f32" else np.float64
    a = sim.field().astype(dtype)
    b = a.copy()
    cx = dtype(sc.diffusion.k * dt_s / sc.hx ** 2)
    cy = dtype(sc.diffusion.k * dt_s / sc.hy ** 2)
    # each method advances from parity 0 and leaves its result where the next
    # one starts again: all of them time the same work on the same data
    methods = {
        "numpy": (1, lambda: numpy_substep(a, b, cx, cy)),
        "npcopy": (1, lambda: np.copyto(b, a)),
        "copy": (n_sub, lambda: [stencil.copy_field(st, s % 2) for s in range(n_sub)]),
        "plain": (n_sub, lambda: [engine.substep_parallel(st, s % 2, s * dt_s, 0) for s in range(n_sub)]),
        "fast": (n_sub, lambda: stencil.advance_field(st, 0, 0.0, n_sub, dt_s, max_fused=1, mass=True)),
    }
    if n_sub > 1:
        methods["blocked"] = (n_sub, lambda: stencil.advance_blocked(st, 0, 0.0, n_sub, dt_s, mass=True))
    compile_s = {}
    for name, (_, f) in methods.items():
        t0 = time.perf_counter()
        f()
        ti.sync()
        compile_s[name] = time.perf_counter() - t0
    times = {name: [] for name in methods}
    cpu = {name: 0.0 for name in methods}
    for _ in range(rounds):
        for name, (_, f) in methods.items():
            c0 = time.process_time()
            t0 = time.perf_counter()
            f()
            ti.sync()
            times[name].append(time.perf_counter() - t0)
            cpu[name] += time.process_time() - c0
    out = {"n": n, "precision": precision, "n_sub": n_sub, "arch": rt.arch, "device": rt.device,
           "threads": runtime.taichi_config().cpu_max_num_threads, "rounds": rounds}
    nodes = n * n
    rate = {name: [nodes * work / dt for dt in times[name]] for name, (work, _) in methods.items()}
    for name in methods:
        out[f"{name}_nodes_per_s"] = max(rate[name])
        out[f"{name}_median_nodes_per_s"] = statistics.median(rate[name])
        # CPU seconds per wall second: the cores this method got (the machine is shared)
        out[f"{name}_cores_busy"] = cpu[name] / sum(times[name])

    def ratio(a, b):
        # side by side: the ratio within each round (same load), then the median
        return statistics.median(x / y for x, y in zip(rate[a], rate[b]))

    out["fast_vs_copy"] = ratio("fast", "copy")
    out["fast_vs_numpy"] = ratio("fast", "numpy")
    out["fast_vs_plain"] = ratio("fast", "plain")
    if n_sub > 1:
        out["blocked_vs_copy"] = ratio("blocked", "copy")
        out["blocked_vs_fast"] = ratio("blocked", "fast")
    out["setup_s"] = setup_s
    out["warmup_s"] = {k: round(v, 3) for k, v in compile_s.items()}
    return out


COLUMNS = ("numpy", "npcopy", "copy", "plain", "fast", "blocked")


def table(rows: list[dict]) -> str:
    head = (f"{'n':>5} {'prec':>4} {'sub':>3} | " + " ".join(f"{c:>7}" for c in COLUMNS)
            + " | fast/copy fast/numpy blocked/copy | cores: fast blocked")
    lines = [head, "-" * len(head)]
    for r in rows:
        rates = " ".join(f"{r[c + '_nodes_per_s'] / 1e9:7.3f}" if c + "_nodes_per_s" in r else f"{'-':>7}"
                         for c in COLUMNS)
        blocked = f"{r['blocked_vs_copy']:12.2f}" if "blocked_vs_copy" in r else f"{'-':>12}"
        cores = f"{r['blocked_cores_busy']:7.2f}" if "blocked_cores_busy" in r else f"{'-':>7}"
        lines.append(f"{r['n']:>5} {r['precision']:>4} {r['n_sub']:>3} | {rates} | "
                     f"{r['fast_vs_copy']:9.2f} {r['fast_vs_numpy']:10.1f} {blocked} | "
                     f"{r['fast_cores_busy']:11.2f} {cores}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=None, help="grid sides (default: 1024 4096)")
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--arch", default=None)
    ap.add_argument("--out", default="benchmarks/stencil.json")
    args = ap.parse_args(argv)
    matrix = MATRIX if args.sizes is None else [(n, p, subs) for n, p, subs in MATRIX if n in args.sizes]
    rows = []
    for n, precision, subs in matrix:
        for n_sub in subs:
            r = measure_stencil(n, precision, n_sub, rounds=args.rounds, arch=args.arch)
            rows.append(r)
            print(table([r]).splitlines()[-1], flush=True)
    from taichi_mas import runtime

    print()
    print("G node-updates/s (best round); ratios: median over rounds of the ratio within a round; "
          "cores: CPU s per wall s")
    print(table(rows))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"environment": {"device": rows[0]["device"], "arch": rows[0]["arch"],
                                               "threads": rows[0]["threads"], "versions": runtime.versions()},
                               "rows": rows}, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
