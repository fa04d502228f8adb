"""Trackers: everything the time loop does besides stepping (STYLE.md rule 6).

A tracker names the steps it wants to look at (``stops``) and is handed the
simulation there (``handle``); the loop advances in chunks that end at those
steps, so a tracker never forces a launch per step.

    initialize(sim) -> None      before the first step
    stops(n_total)  -> iterable  step indices (0 < n <= n_total) to stop at
    handle(sim)     -> None      at each stop, after the rows were pulled
    finalize(sim)   -> None      after the final row
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from . import engine
from .layouts import obstacle_positions
from .mobile import positions


class Tracker:
    interval = 0  # steps; 0 = only at the end

    def initialize(self, sim) -> None:
        pass

    def stops(self, n_total: int):
        if self.interval <= 0:
            return ()
        return range(self.interval, n_total + 1, self.interval)

    def handle(self, sim) -> None:
        pass

    def finalize(self, sim) -> None:
        pass


class Progress(Tracker):
    """A one-line progress bar on stderr; silent unless it is a terminal.

    The estimate of the time left comes from the rate since the first stop:
    the first chunk also compiles the kernels (seconds, once), which a rate
    since the start would spread over the whole run. Work after the last step
    (drawing the animation's frames) reports as a phase of its own, so the
    bar never says "0 s left" while work remains.
    """

    def __init__(self, n_steps: int, enabled: bool | None = None, stream=None, label: str = "run",
                 clock=time.perf_counter, n_updates: int = 100):
        self.stream = stream or sys.stderr
        if enabled is None:
            enabled = self.stream.isatty() and not _ci()
        self.enabled = enabled
        self.interval = max(1, n_steps // n_updates)
        self.label = label
        self.clock = clock
        self._phase = None
        self._open = False  # a bar line is on the screen without its newline

    def stops(self, n_total):
        # a silent bar must not cut the run into chunks
        return super().stops(n_total) if self.enabled else ()

    def initialize(self, sim):
        self.t0 = self.clock()
        self.last = -1.0
        self.first = None  # (clock, step) at the first stop, once the kernels are compiled

    def handle(self, sim):
        if self.enabled:
            self._show(f"{self.label} simulate", sim.n, sim.n_total, f"t = {sim.t:8.3f} s")

    def phase(self, name: str, done: int, total: int, unit: str = "") -> None:
        """Report work after the time loop, e.g. phase("render", k, n_frames, "frames")."""
        if not self.enabled:
            return
        if self._phase != name:
            self._phase = name
            self.end()
            self.first = None
        self._show(f"{self.label} {name}", done, total, f"{done}/{total} {unit}".rstrip())

    def _show(self, label, done, total, what):
        now = self.clock()
        if now - self.last < 0.1 and done < total:
            return
        self.last = now
        if self.first is None:
            self.first = (now, done)
        t_first, n_first = self.first
        frac = done / max(total, 1)
        if done > n_first and now > t_first:
            left = f"{(now - t_first) / (done - n_first) * (total - done):6.1f} s left"
        else:
            left = "estimating"
        bar = "#" * int(30 * frac)
        self.stream.write(f"\r{label} [{bar:<30}] {100 * frac:5.1f}%  {what}  {now - self.t0:6.1f} s elapsed, {left} ")
        self.stream.flush()
        self._open = True

    def end(self) -> None:
        """Close the bar's line (after the time loop, or after a phase)."""
        if self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False

    def finalize(self, sim):
        self.end()


def _ci() -> bool:
    return bool(os.environ.get("CI"))


class Diverged(RuntimeError):
    """NaN or inf appeared; the message names the step, the member and the likely fix."""


class NaNCheck(Tracker):
    """Stops the run as soon as a row holds NaN/inf (d_obs is NaN by design)."""

    def __init__(self, interval: int = 50):
        self.interval = interval

    def handle(self, sim):
        rows = sim.rows[-1]
        n_r = sim.shape.n_robots
        cols = [engine.C_MASS, engine.C_SUM] + [engine.N_BASE + engine.N_PER_ROBOT * r + k
                                               for r in range(n_r) for k in range(engine.R_DOBS)]
        bad = ~np.isfinite(rows[:, :, cols])
        if bad.any():
            b, k, _ = np.argwhere(bad)[0]
            t = rows[b, k, engine.C_T]
            sc = sim.scenarios[b]
            raise Diverged(
                f"{sc.source_file or sc.name}: NaN/inf appeared at t = {t:g} s (member {b}). "
                f"The explicit scheme ran with {sim.shape.substeps} substep(s) of dt/s = "
                f"{sc.time.dt / sim.shape.substeps:g} s; a Robin coefficient C2 > 0 makes the field grow "
                "without bound, and a huge source or K_c can overflow: check boundary.*.C2, sources.*.strength, "
                "control.K_c, or set time.substeps = 0 (automatic).")

    def finalize(self, sim):
        self.handle(sim)


class Snapshots(Tracker):
    """Keeps the full state at given times (for figures and frames)."""

    def __init__(self, times, dt: float):
        self.steps = sorted({int(round(t / dt)) for t in times})
        self.saved: dict[int, dict] = {}

    def stops(self, n_total):
        return [n for n in self.steps if 0 < n <= n_total]

    def initialize(self, sim):
        if 0 in self.steps:
            self.saved[0] = capture(sim)

    def handle(self, sim):
        if sim.n in self.steps and sim.n not in self.saved:
            self.saved[sim.n] = capture(sim)

    def checkpoint_state(self) -> dict:
        return {"saved": self.saved}

    def restore_state(self, state: dict) -> None:
        self.saved = state["saved"]


def capture(sim, b: int = 0) -> dict:
    """The state of member b now, as NumPy arrays (a copy; never on the hot path)."""
    rob = sim.robots()
    sc = sim.scenarios[b]
    out = {
        "t": sim.t,
        "rho": sim.field(b, dtype=None),  # in the run's precision: an f32 run's snapshot is half the size
        "pos": rob["pos"][b].copy(),
        "vel": rob["vel"][b].copy(),
        "centroid": rob["centroid"][b].copy(),
        "release": rob["release"][b].copy(),
        "labels": sim.labels()[b].copy(),
        "readings": sim.readings()[b].copy(),
        "obstacles": obstacle_positions(sc, sim.t),
    }
    if sim.st.moving_sensors:
        out["sensor_xy"] = positions(sim.st)  # where they are now
    return out


SHORT_RUN_NODE_UPDATES = 1e9  # about a second of stepping: below it the bar moves in 5 % steps


def update_count(sim) -> int:
    """How often the progress bar (and the checkpointer, at the same steps)
    stops a run: every update stops it for a chunk's rows (0.2 ms each on
    the paper run: 100 updates made its 9.6 ms of stepping 30 ms, 20 make it
    12.8), so a short run gets 20, a long one 100."""
    work = sim.shape.B * sim.shape.nx * sim.shape.ny * sim.shape.substeps * sim.n_total
    return 100 if work > SHORT_RUN_NODE_UPDATES else 20


def default_trackers(sim, quiet: bool = False, label: str = "run"):
    n_updates = update_count(sim)
    return [Progress(sim.n_total, enabled=False if quiet else None, label=label, n_updates=n_updates),
            NaNCheck(interval=max(1, min(sim.n_total, 500)))]


__all__ = ["Tracker", "Progress", "NaNCheck", "Diverged", "Snapshots", "capture", "default_trackers", "update_count"]
