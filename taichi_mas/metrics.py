"""Summary numbers of one member's series, and the files a run writes."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from . import engine


def column_names(n_robots: int, gabriel: bool) -> list[str]:
    names = ["t", "mass", "sensor_sum", "safe_fraction"]
    if gabriel:
        names.append("overlap_fraction")
    names += ["n_unavoidable", "source_in", "released", "boundary_out", "overdose_fraction"]
    for i in range(1, n_robots + 1):
        names += [f"{k}_{i}" for k in ("x", "y", "vx", "vy", "cx", "cy", "u", "d_obs", "released")]
    return names


def select_columns(rows: np.ndarray, n_robots: int, gabriel: bool) -> np.ndarray:
    """The engine's fixed column layout -> the columns of series.csv."""
    idx = [engine.C_T, engine.C_MASS, engine.C_SUM, engine.C_SAFE]
    if gabriel:
        idx.append(engine.C_OVERLAP)
    idx += [engine.C_UNAVOIDABLE, engine.C_SOURCE_IN, engine.C_RELEASED, engine.C_BOUNDARY_OUT, engine.C_OVERDOSE]
    idx += list(range(engine.N_BASE, engine.N_BASE + engine.N_PER_ROBOT * n_robots))
    return rows[:, idx]


def residuals(rows: np.ndarray) -> np.ndarray:
    """The ledger's residual at every row (docs/model.md §13):
    mass(n) - mass(0) - source_in(n) + released(n) + boundary_out(n)."""
    m = rows[:, engine.C_MASS]
    return m - m[0] - rows[:, engine.C_SOURCE_IN] + rows[:, engine.C_RELEASED] + rows[:, engine.C_BOUNDARY_OUT]


def ledger(rows: np.ndarray) -> dict:
    """Where the mass went: summary.json's ``ledger``."""
    last = rows[-1]
    return {"mass_initial": float(rows[0, engine.C_MASS]), "mass_final": float(last[engine.C_MASS]),
            "source_in": float(last[engine.C_SOURCE_IN]), "released": float(last[engine.C_RELEASED]),
            "boundary_out": float(last[engine.C_BOUNDARY_OUT]),
            "max_residual": float(np.max(np.abs(residuals(rows))))}


def ledger_line(led: dict) -> str:
    """The ledger in one line, for the run summary."""
    return (f"ledger: mass {led['mass_initial']:.6g} -> {led['mass_final']:.6g} = {led['mass_initial']:.6g}"
            f" + source {led['source_in']:.6g} - released {led['released']:.6g}"
            f" - boundary {led['boundary_out']:.6g} (largest residual {led['max_residual']:.2g})")


def summarize(rows: np.ndarray, sc) -> dict:
    """The paper's headline numbers from one member's engine rows."""
    t = rows[:, engine.C_T]
    s = rows[:, engine.C_SUM]
    safe = rows[:, engine.C_SAFE]
    k = int(np.argmax(s))
    peak = float(s[k])
    after = s[k:]
    rises = np.diff(after)
    out = {
        "peak_sensor_sum": peak,
        "t_peak": float(t[k]),
        "final_sensor_sum": float(s[-1]),
        "final_over_peak": float(s[-1] / peak) if peak > 0 else math.nan,
        # monotone: no step after the peak rises by more than round-off
        "monotone_after_peak": bool(np.all(rises <= 1e-12 * max(abs(peak), 1e-300))),
        "max_rise_after_peak": float(max(rises.max(initial=0.0), 0.0)),
        "final_mass": float(rows[-1, engine.C_MASS]),
        "final_safe_fraction": float(safe[-1]),
        "final_overdose_fraction": float(rows[-1, engine.C_OVERDOSE]),
        "ledger": ledger(rows),
    }
    at = {}
    for sec in range(1, 6):
        j = int(np.argmin(np.abs(t - sec)))
        if abs(t[j] - sec) <= 0.5 * sc.time.dt + 1e-12:
            at[str(sec)] = float(safe[j])
    out["safe_fraction_at"] = at
    n_r = sc.n_robots
    dmin = []
    for r in range(n_r):
        d = rows[:, engine.N_BASE + engine.N_PER_ROBOT * r + engine.R_DOBS]
        dmin.append(float(np.nanmin(d)) if np.isfinite(d).any() else None)
    out["min_obstacle_distance"] = dmin
    unav = rows[:, engine.C_UNAVOIDABLE]
    out["unavoidable_collision_steps"] = int(np.count_nonzero(unav > 0))
    out["K_c"] = sc.control.K_c
    if sc.voronoi.model == "gabriel":
        out["max_overlap_fraction"] = float(rows[:, engine.C_OVERLAP].max())
    # recovery (docs/model.md §10): the first time after the safe share's
    # lowest point at which 90 % of the sensors are safe again; 0 where it
    # never fell below 90 % (nothing to recover from), None if it never recovers
    k_low = int(np.argmin(safe))
    hit = np.nonzero(safe[k_low:] >= 0.9)[0]
    if safe[k_low] >= 0.9:
        out["t_safe_90"] = 0.0
    else:
        out["t_safe_90"] = float(t[k_low + hit[0]]) if len(hit) else None
    out["min_safe_fraction"] = float(safe[k_low])
    out["t_min_safe"] = float(t[k_low])
    return out


def write_series(path: Path, rows: np.ndarray, n_robots: int, gabriel: bool) -> None:
    names = column_names(n_robots, gabriel)
    data = select_columns(rows, n_robots, gabriel)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        for row in data:
            # repr of a float round-trips exactly; NaN (no obstacle) is left empty
            w.writerow(["" if not math.isfinite(v) else repr(float(v)) for v in row])


def read_series(path: Path) -> dict[str, np.ndarray]:
    with open(path) as f:
        r = csv.reader(f)
        names = next(r)
        data = [[float(v) if v else math.nan for v in row] for row in r]
    arr = np.array(data, dtype=np.float64).reshape(-1, len(names))
    return {n: arr[:, i] for i, n in enumerate(names)}


def write_json(path: Path, obj) -> None:
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, (np.floating,)):
            return clean(float(x))
        if isinstance(x, (np.integer,)):
            return int(x)
        return x
    Path(path).write_text(json.dumps(clean(obj), indent=2) + "\n")
