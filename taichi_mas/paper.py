"""`taichi-mas paper`: the paper's Sec. V rerun, claim by claim.

Four runs of the paper config on the same field and source: CVT (the paper's
method), uniform (robots stay where they start), uncontrolled (no release),
and CVT without the obstacle (to measure what avoidance costs the control).
The report sets each claim of Sec. V beside our number and says whether it
holds, by a criterion written in the table; nothing is tuned except K_c,
whose one calibration (:func:`calibrate`) the config states.
"""

from __future__ import annotations

import math
import shutil
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from . import engine
from .config import ConfigError, Scenario, _override_at_fault
from .metrics import write_json
from .render.figures import plot_dir
from .runner import run_scenario, shown_path


TARGET_FINAL_OVER_PEAK = 0.34  # paper Sec. V, Fig. 8
PAPER_T = 5.0  # the paper's runs end at t = 5 s, and its claims are about 1..5 s


def check_paper_config(sc: Scenario, overrides=()) -> None:
    """The report compares with the paper's Sec. V: the runs must cover its
    times, its source, its robots 3 and 4 and its obstacle."""
    def refuse(msg, keys):
        item = _override_at_fault(keys, overrides)
        where = f"{sc.source_file} --set {item}" if item else sc.source_file or sc.name
        raise ConfigError(f"{where}: {msg}; `taichi-mas run` runs any config", key=keys)

    if sc.time.T < PAPER_T:
        refuse(f"time.T = {sc.time.T:g} s is shorter than the paper's {PAPER_T:g} s, which the report's claims "
               f"(t = 1 to 5 s) need", ("time.T",))
    if not sc.robots.t_react < 1.0:
        refuse(f"robots.t_react = {sc.robots.t_react:g} s: the report's claims follow the robots from t = 1 s on, "
               "so they must act before", ("robots.t_react",))
    if sc.sensors.layout == "none":
        refuse("the report's claims are about the sensors' readings: set sensors.layout", ("sensors.layout",))
    if not sc.sources or sc.n_robots < 4 or not sc.obstacles:
        refuse(f"the report's claims are about a source, robots 3 and 4 and an obstacle: this config has "
               f"{len(sc.sources)} source(s), {sc.n_robots} robot(s), {len(sc.obstacles)} obstacle(s)",
               ("sources", "robots.positions", "robots.count", "robots.layout", "obstacles"))


def _mode(sc: Scenario, mode: str) -> Scenario:
    return replace(sc, control=replace(sc.control, mode=mode))


def final_over_peak(sc: Scenario, K_c: float) -> float:
    s = replace(sc, control=replace(sc.control, K_c=K_c, mode="cvt"))
    return run_scenario(s, None, quiet=True, render=False).summary["final_over_peak"]


def calibrate(sc: Scenario, target: float = TARGET_FINAL_OVER_PEAK, lo: float = 0.005, hi: float = 1.0,
              tol: float = 1e-4) -> tuple[float, list[tuple[float, float]]]:
    """Bisection on K_c for final/peak of the sum of readings = target.

    final/peak falls as K_c grows over [lo, hi] (more release, less left);
    the bracket is checked first. Returns K_c and the (K_c, ratio) trail.
    """
    trail = [(lo, final_over_peak(sc, lo)), (hi, final_over_peak(sc, hi))]
    if not trail[0][1] > target > trail[1][1]:
        raise ValueError(f"final/peak = {target} is not bracketed by K_c in [{lo}, {hi}]: {trail}")
    a, b = lo, hi
    while b - a > tol * a:
        m = 0.5 * (a + b)
        r = final_over_peak(sc, m)
        trail.append((m, r))
        a, b = (m, b) if r > target else (a, m)
    return round(0.5 * (a + b), 6), trail


def _robot_xy(rows, r):
    base = engine.N_BASE + engine.N_PER_ROBOT * r
    return rows[:, base + engine.R_X], rows[:, base + engine.R_Y]


def claims(runs: dict, sc: Scenario) -> list[dict]:
    """The table of the report: claim, paper, ours, holds, criterion."""
    cvt, uni, unc, free = (runs[k].summary for k in ("cvt", "uniform", "uncontrolled", "cvt_no_obstacle"))
    rows = runs["cvt"].rows
    t = rows[:, engine.C_T]
    out = []

    def add(fig, claim, paper, ours, holds, criterion, why=""):
        out.append({"figure": fig, "claim": claim, "paper": paper, "ours": ours, "holds": bool(holds),
                    "criterion": criterion, "why_not": why})

    r = cvt["final_over_peak"]
    add("Fig. 8", "sum of sensor readings at t = 5 s relative to its peak", "34 %", f"{100 * r:.1f} %",
        abs(r - 0.34) < 0.005, "|ours - 34 %| < 0.5 % (this is the K_c calibration, docs/model.md §7)")
    add("Fig. 8", "the sum falls monotonically after its peak", "monotonic",
        f"peak {cvt['peak_sensor_sum']:.3f} at t = {cvt['t_peak']:.3f} s; largest rise after it "
        f"{cvt['max_rise_after_peak']:.2e}", cvt["monotone_after_peak"],
        "no step after the peak rises by more than 1e-12 of the peak")
    add("Fig. 8", "without control the amount keeps growing (no neutraliser)",
        "uncontrolled curve rises to ~20(1 - e^-5) less the boundary share",
        f"uncontrolled: final {unc['final_sensor_sum']:.3f} = {100 * unc['final_over_peak']:.1f} % of its peak; "
        f"20(1 - e^-5) = {20 * (1 - math.exp(-5)):.3f}",
        unc["final_over_peak"] > 0.99 and unc["final_sensor_sum"] > 3 * cvt["final_sensor_sum"],
        "uncontrolled final/peak > 99 % and > 3x the CVT final sum")
    d = cvt["min_obstacle_distance"]
    d3, d4 = d[2], d[3]
    add("Fig. 6", "a minimum distance of about 0.05 between the obstacle and robots 3, 4", "0.05",
        f"robot 3: {d3:.4f}, robot 4: {d4:.4f}; unavoidable-collision steps: {cvt['unavoidable_collision_steps']}",
        min(d3, d4) >= 0.045 and cvt["unavoidable_collision_steps"] == 0,
        "both minima >= 0.045 (0.05 within 10 %) and no step with collision unavoidable",
        "" if min(d3, d4) >= 0.045 else "the repulsive field (rho_0 = 0.05) only acts inside 0.05 of the "
        "stopping distance, so it cannot hold 0.05 exactly; see the Fig. 6 plot")
    dcol = [rows[:, engine.N_BASE + engine.N_PER_ROBOT * k + engine.R_DOBS] for k in (2, 3)]
    t_close = [float(t[np.nanargmin(x)]) for x in dcol]
    add("Figs. 2-4", "the obstacle passes robots 3 and 4 between t = 1.0 and 1.8 s", "1.0-1.8 s",
        f"closest approach at t = {t_close[0]:.2f} s (robot 3), {t_close[1]:.2f} s (robot 4)",
        all(0.9 <= x <= 1.9 for x in t_close), "both closest approaches within [0.9, 1.9] s")
    eff = abs(cvt["final_over_peak"] - free["final_over_peak"])
    add("Sec. V", "avoidance has no significant effect on the feedback control", "no significant effect",
        f"final/peak {100 * cvt['final_over_peak']:.2f} % with the obstacle, "
        f"{100 * free['final_over_peak']:.2f} % without", eff < 0.02,
        "final/peak with and without the obstacle differ by < 2 percentage points")
    # the route: toward the source first, then outward
    src = np.array(sc.sources[0].position)
    dist = np.mean([np.hypot(*(np.stack(_robot_xy(rows, k)) - src[:, None])) for k in range(sc.n_robots)], axis=0)
    i_react = int(round(sc.robots.t_react / sc.time.dt))
    i1 = int(round(1.0 / sc.time.dt))
    k_min = int(np.argmin(dist))
    add("Fig. 7", "the robots first move toward the source", "toward the source",
        f"mean robot-source distance {dist[i_react]:.3f} at t = {sc.robots.t_react} s, {dist[i1]:.3f} at t = 1.0 s",
        dist[i1] < dist[i_react], "mean distance at t = 1.0 s below that at t_react")
    add("Figs. 5, 7", "then they move outwards, toward the boundary, to track the diffused pollution",
        "outwards after the peak is suppressed",
        f"mean distance smallest ({dist[k_min]:.3f}) at t = {t[k_min]:.2f} s, {dist[-1]:.3f} at t = 5 s",
        dist[-1] > dist[k_min] + 0.02 and t[k_min] < 4.0,
        "the mean distance grows by > 0.02 after its minimum, reached before t = 4 s")
    later = t >= 2.0
    su = runs["uniform"].rows[:, engine.C_SAFE]
    sv = rows[:, engine.C_SAFE]
    beat = bool(np.all(sv[later] > su[later]))
    add("Fig. 10", "CVT's share of safe sensors beats the uniform layout's from t = 2 s on", "CVT above uniform",
        "CVT/uniform at t = 2, 3, 4, 5 s: " + ", ".join(
            f"{100 * cvt['safe_fraction_at'][k]:.1f}/{100 * uni['safe_fraction_at'][k]:.1f} %" for k in "2345"),
        beat, "CVT > uniform at every step with t >= 2 s",
        "" if beat else f"uniform is ahead at {int(np.sum(sv[later] <= su[later]))} of {int(later.sum())} steps")
    tc, tu = cvt["t_safe_90"], uni["t_safe_90"]
    add("Fig. 10", "the polluted area recovers faster with CVT", "CVT recovers quickly, uniform slowly",
        f"back to 90 % safe sensors after the dip at t = {tc if tc is not None else 'never'} s (CVT), "
        f"{tu if tu is not None else 'never'} (uniform); lowest share {100 * cvt['min_safe_fraction']:.1f} % "
        f"(CVT), {100 * uni['min_safe_fraction']:.1f} % (uniform)",
        tc is not None and (tu is None or tc < tu),
        "CVT is back to 90 % safe sensors (after the lowest point) earlier than uniform")
    return out


def report_markdown(table: list[dict], sc: Scenario, runs: dict) -> str:
    lines = [
        f"# {sc.name}: the paper's Sec. V, rerun",
        "",
        "Generated by `taichi-mas paper` (see README). Config: `configs/paper_icma05.toml`; every value",
        "there cites the paper or docs/model.md. The one tuned number is the release gain",
        f"K_c = {sc.control.K_c} (mass/s per unit concentration), calibrated so that the first row holds.",
        "",
        "| figure | claim | paper | ours | holds | criterion |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in table:
        mark = "yes" if r["holds"] else "**no**"
        lines.append(f"| {r['figure']} | {r['claim']} | {r['paper']} | {r['ours']} | {mark} | {r['criterion']} |")
    misses = [r for r in table if not r["holds"]]
    if misses:
        lines += ["", "## Where we do not reproduce the paper", ""]
        for r in misses:
            lines.append(f"- **{r['figure']}, {r['claim']}**: {r['why_not'] or 'see the numbers above.'}")
    lines += ["", "## Runs", "", "| run | final/peak | t_peak [s] | safe at 5 s |", "| --- | --- | --- | --- |"]
    for k, res in runs.items():
        s = res.summary
        lines.append(f"| {k} | {100 * s['final_over_peak']:.1f} % | {s['t_peak']:.3f} | "
                     f"{100 * s['safe_fraction_at'].get('5', float('nan')):.1f} % |")
    lines += ["", "## Where the mass went", "",
              "The ledger of each run (docs/model.md §13): the field's mass at the end is its mass at the start "
              "plus what the source put in, less the neutraliser released and what left through the boundary; "
              "the residual is the largest gap over the run (round-off). Fig. 11 draws the CVT run's books over "
              "time.", "",
              "| run | mass at 0 | source in | released | boundary out | mass at T | largest residual |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for k, res in runs.items():
        g = res.summary["ledger"]
        lines.append(f"| {k} | {g['mass_initial']:.6g} | {g['source_in']:.6g} | {g['released']:.6g} | "
                     f"{g['boundary_out']:.3g} | {g['mass_final']:.6g} | {g['max_residual']:.1e} |")
    lines += ["", "![Fig. 11](fig11_ledger.png)"]
    lines += ["", f"Precision {runs['cvt'].summary['precision']}. Where each run ran and how long it took "
              "(device, versions, timings) is in its folder's `run_info.json`, which is not committed: it",
              "differs from machine to machine, and everything in this folder that is committed does not.", ""]
    return "\n".join(lines)


def variants(sc: Scenario) -> dict[str, Scenario]:
    """The paper's four runs: CVT, the uniform layout, no control, CVT without the obstacle."""
    return {
        "cvt": _mode(sc, "cvt"),
        "uniform": _mode(sc, "uniform"),
        "uncontrolled": _mode(sc, "uncontrolled"),
        "cvt_no_obstacle": replace(_mode(sc, "cvt"), obstacles=()),
    }


def reproduce(sc: Scenario, out: Path, quiet: bool = False, render: bool = True) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    runs = {}
    for name, v in variants(sc).items():
        t0 = time.perf_counter()
        res = run_scenario(v, out / name, quiet=quiet, render=render and name == "cvt", label=name)
        runs[name] = res
        if not quiet:
            print(f"{name:16s} final/peak {100 * res.summary['final_over_peak']:5.1f} %   "
                  f"({time.perf_counter() - t0:.2f} s with compile and output)")
    gif = out / "cvt" / f"{sc.name}.gif"
    if gif.exists():
        shutil.move(str(gif), out / gif.name)
        cvt = runs["cvt"].summary
        if "render" in cvt:  # where it is now, for the summary.json beside it
            cvt["render"]["path"] = shown_path(out / gif.name)
            write_json(out / "cvt" / "summary.json", cvt)
    table = claims(runs, sc)
    md = report_markdown(table, sc, runs)
    (out / "report.md").write_text(md)
    write_json(out / "claims.json", table)
    if render:
        figs = plot_dir(out)
        if not quiet:
            print(f"figures: {', '.join(p.name for p in figs)}")
    if not quiet:
        print(md)
    return {"table": table, "runs": runs}
