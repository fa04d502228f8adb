"""Members grouped into batches that share their fields' sizes
(simulation.BATCH_RULE), and one batch run as one Simulation."""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

import numpy as np

from .. import config as cfg, engine, metrics
from ..engine import n_columns
from ..runtime import current
from ..errors import ConfigError
from ..simulation import Simulation, batch_key as key, check_run
from ..trackers import Tracker
from .spec import ROWS_BUDGET_BYTES, Member, Plan


def check_members(plan: Plan) -> None:
    """What a Simulation of each member refuses before its first step beyond
    the config's own checks (simulation.check_run: the driver's refusals, the
    controller with its params, the initial field), named by the member,
    before any batch runs."""
    for m in plan.members:
        try:
            check_run(m.scenario, whole=True)
        except ConfigError as e:
            msg = str(e)
            src = plan.source
            raise ConfigError(m.where(src) + msg[len(src):] if msg.startswith(src + ":") else msg,
                              key=e.keys) from None


# --- batches ------------------------------------------------------------------

def batch_key(sc: cfg.Scenario) -> tuple:
    """What members of one batch must share: simulation.BATCH_RULE."""
    return key(sc)


def member_bytes(sc: cfg.Scenario) -> int:
    return 2 * (sc.n_steps + 1) * n_columns(sc.n_robots) * 8


@dataclass(frozen=True)
class Batch:
    index: int
    members: tuple[Member, ...]
    size: int  # members simulated, padding included (one size per group: one compilation)


def make_batches(members, max_batch: int, min_batches: int = 1) -> list[Batch]:
    """Groups of equal batch_key, each cut into equal-size batches of at most
    max_batch members (and the memory cap), at least min_batches per group
    where it has that many members."""
    groups: dict[tuple, list[Member]] = {}
    for m in members:
        groups.setdefault(batch_key(m.scenario), []).append(m)
    out = []
    for ms in groups.values():
        cap = max(1, min(max_batch, ROWS_BUDGET_BYTES // member_bytes(ms[0].scenario)))
        n = max(math.ceil(len(ms) / cap), min(min_batches, len(ms)))
        size = math.ceil(len(ms) / n)
        chunks = [ms[i:i + size] for i in range(0, len(ms), size)]
        for c in chunks:
            out.append(Batch(len(out), tuple(c), size))
    return out


def run_batch(scenarios: list[cfg.Scenario], n_real: int, want_series: bool = False,
              on_progress=None) -> tuple[list[dict], dict]:
    """Simulate scenarios as one batch in this process's Taichi runtime.

    Returns the first n_real members' results ({"metrics", "status", and
    "rows" when want_series}) and the batch's timings.
    """
    B = len(scenarios)
    sim = Simulation(scenarios)
    trackers = []
    if on_progress is not None:
        class _Report(Tracker):
            interval = max(1, sim.n_total // 20)

            def handle(self, s):
                on_progress(n_real * s.n / s.n_total)
        trackers.append(_Report())
    t0 = time.perf_counter()
    sim.run(trackers)
    total = time.perf_counter() - t0
    results = []
    for b in range(n_real):
        rows = sim.series(b)
        m = metrics.summarize(rows, scenarios[b])
        ok = bool(np.isfinite(rows[:, [engine.C_MASS, engine.C_SUM]]).all())
        r = {"status": "ok" if ok else "diverged", "metrics": metric_row(m, scenarios[b])}
        if want_series:
            r["rows"] = rows
            r["n_robots"] = sim.shape.n_robots
            r["gabriel"] = sim.shape.gabriel
        results.append(r)

    rt = current()
    info = {"B": B, "members": n_real, "engine": sim.engine, "chunk_steps": sim.chunk_steps,
            "steps": sim.n_total, "compile_time_s": sim.compile_time_s, "wall_time_s": sim.wall_time_s,
            "total_time_s": total, "arch": rt.arch, "device": rt.device, "pid": os.getpid()}
    return results, info


def metric_row(m: dict, sc: cfg.Scenario) -> dict:
    out = {"n_robots": sc.n_robots}
    for k in ("peak_sensor_sum", "t_peak", "final_sensor_sum", "final_over_peak", "monotone_after_peak",
              "max_rise_after_peak", "final_mass", "final_safe_fraction"):
        out[k] = m[k]
    for s in range(1, 6):
        out[f"safe_fraction_at_{s}"] = m["safe_fraction_at"].get(str(s))
    out["min_safe_fraction"] = m.get("min_safe_fraction")
    out["t_min_safe"] = m.get("t_min_safe")
    out["t_safe_90"] = m["t_safe_90"]
    d = [x for x in m["min_obstacle_distance"] if x is not None]
    out["min_obstacle_distance"] = min(d) if d else None
    out["unavoidable_collision_steps"] = m["unavoidable_collision_steps"]
    out["max_overlap_fraction"] = m.get("max_overlap_fraction")
    return out
