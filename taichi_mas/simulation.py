"""The sequencer: a batch of scenarios advanced through docs/model.md §11.

``Simulation([sc_1, ..., sc_B])`` owns the Taichi fields of one batch (a
leading axis B on every per-scenario field) and advances all members in the
same kernel launches. ``run(trackers)`` is the time loop: it advances in
chunks that end wherever a tracker asked to look, and trackers (progress,
NaN check, snapshots, frames) do everything else.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import taichi as ti

from . import drivers, engine, fields, mobile, params as I
from .budget import estimate
from .config import Scenario, naming_overrides
from .controllers import build, load_class
from .errors import ConfigError, SimulationError
from .layouts import sensor_positions
from .runtime import current
from .state import BATCH_RULE, SENSOR_BLOCK, Shape, State, batch_key, batch_shape, check_batch, states


__all__ = ["Simulation", "SimulationError", "check_run", "load_initial_file", "BATCH_RULE", "SENSOR_BLOCK", "Shape", "State",
           "batch_key", "batch_shape", "check_batch"]

def load_initial_file(sc: Scenario) -> np.ndarray:
    """initial.path, checked: shape (nx, ny), finite (the one host copy of a
    grid that a set-up makes: the file's own)."""
    nx, ny, ini = sc.grid.nx, sc.grid.ny, sc.initial
    path = Path(ini.path)
    if not path.is_absolute() and sc.source_file and not sc.source_file.startswith("<"):
        path = Path(sc.source_file).parent / path
    where = f"{sc.source_file}: initial.path = {ini.path!r}"
    try:
        f = np.load(path, allow_pickle=False)
    except OSError as e:
        raise ConfigError(f"{where}: cannot read {path} ({e.strerror or e})", key="initial.path") from None
    except ValueError:
        raise ConfigError(f"{where}: {path} is not a NumPy .npy array (numpy.save writes one)",
                          key="initial.path") from None
    if not isinstance(f, np.ndarray):
        raise ConfigError(f"{where}: {path} is an .npz archive; give one array as a .npy file (numpy.save)",
                          key="initial.path")
    if f.shape != (nx, ny):
        raise ConfigError(f"{sc.source_file}: initial.path {ini.path!r} has shape {f.shape}; "
                          f"it must be (grid.nx, grid.ny) = ({nx}, {ny}), index [i, j] = node (i*hx, j*hy)",
                          key="initial.path")
    if not np.issubdtype(f.dtype, np.floating) and not np.issubdtype(f.dtype, np.integer):
        raise ConfigError(f"{sc.source_file}: initial.path {ini.path!r} holds {f.dtype} values; it must hold numbers",
                          key="initial.path")
    if not np.all(np.isfinite(f)):
        raise ConfigError(f"{sc.source_file}: initial.path {ini.path!r} holds NaN or inf values", key="initial.path")
    return np.ascontiguousarray(f, dtype=np.float64)


def check_run(sc: Scenario, engine_name: str | None = None, whole: bool = False) -> str:
    """What a Simulation of sc refuses before its first step beyond
    config.validate (which imports no Taichi and runs no user code): the
    driver's refusals and the loading of control.controller; with whole
    (`taichi-mas check`), also what a Simulation meets while it sets up:
    the controller built with its control.params, and initial.path read.
    Each a ConfigError naming the key, or the --set that gave it. Returns
    the driver."""
    with naming_overrides(sc):
        name = drivers.choose(sc, engine_name)
        if sc.control.controller:
            build(sc) if whole else load_class(sc)
        if whole and sc.initial.type == "file":
            load_initial_file(sc)
    return name


class Simulation:
    """A batch of B scenarios (B = 1 for a single run)."""

    def __init__(self, scenarios: Scenario | list[Scenario], engine_name: str | None = None,
                 chunk_steps: int | None = None):
        if isinstance(scenarios, Scenario):
            scenarios = [scenarios]
        self.scenarios = list(scenarios)
        base = self.scenarios[0]
        self.n_total = base.n_steps
        self.engine = name = check_run(base, engine_name)
        self.chunk_steps = max(1, chunk_steps or drivers.default_chunk_steps(base, len(self.scenarios), name))
        # before any field is allocated: the process itself is resident, and
        # so are the fields of a shape already built in it
        bud = estimate(self.scenarios, current().precision, render=False, engine=name, chunk_steps=self.chunk_steps)
        flags = dict(sensors_on_nodes=False, noisy=False)
        cached = any(replace(k, **flags) == bud.shape and d == name for k, d in states())
        bud.without("process", *(("fields",) if cached else ())).refuse_if_too_big()
        self.shape = batch_shape(self.scenarios, self.chunk_steps)
        self._st = State.get(self.shape, drivers.DRIVERS[name])
        with naming_overrides(base):
            self.driver = drivers.make(name, self)
        self.sensor_positions = sensor_positions(base)
        self.compile_time_s = 0.0
        initial = {b: load_initial_file(sc) for b, sc in enumerate(self.scenarios) if sc.initial.type == "file"}
        self.reset(initial)
        self._warm_up()  # every kernel a step runs, compiled now: the first advance is as fast as the next
        self._restart(initial)  # the warm-up's step -1 moved the field and the ledger: start them again

    @property
    def st(self) -> State:
        """The fields of this batch. Simulations of one shape and driver share
        one set of fields (a new set means compiling every kernel again), so building a
        second one takes them over; every access of the first then refuses
        instead of reading or advancing the other's state."""
        if self._st.owner is not self:
            raise SimulationError(
                f"this Simulation ({self.scenarios[0].name!r}, B = {self.shape.B}) no longer owns its fields: "
                "a Simulation of the same shape built since then took them over. Keep one Simulation of a "
                "shape alive at a time, take what you need from this one first, or call its reset() to "
                "start it again from t = 0")
        return self._st

    # --- set-up -----------------------------------------------------------
    def reset(self, initial: dict | None = None):
        """Take over the fields and start again from t = 0. initial: member ->
        its initial.path array, where already loaded (construction loads each
        once for its two set-ups)."""
        self._st.owner = self
        st, sh, B = self.st, self.shape, self.shape.B
        tables = {name: I.Table(decl, getattr(st, name).shape, np.float64 if et == ti.f64 else np.int32)
                  for name, (decl, et) in I.STRUCTS.items()}
        par, ipar, src, src_flag, ob, ob_flag, bc = (tables[k] for k in I.STRUCTS)
        src_wp = np.zeros((B, max(sh.n_sources, 1), max(sh.max_src_wp, 1), 2))
        src_nwp = np.ones((B, max(sh.n_sources, 1)), dtype=np.int32)
        ob_wp = np.zeros((B, max(sh.n_obstacles, 1), max(sh.max_ob_wp, 1), 2))
        ob_nwp = np.ones((B, max(sh.n_obstacles, 1)), dtype=np.int32)
        nr = max(sh.n_robots, 1)
        pos = np.zeros((B, nr, 2))
        comm = np.zeros((B, nr))
        for b, sc in enumerate(self.scenarios):
            I.member_tables(sc, par, ipar, bc, b)
            for k, s in enumerate(sc.sources):
                src[(b, k), "a0"], src[(b, k), "decay"], src[(b, k), "speed"] = s.strength, s.decay, s.speed
                src[(b, k), "t_on"] = s.t_on
                src_flag[(b, k), "exp_profile"] = int(s.profile == "exp")
                src_flag[(b, k), "ends"] = int(math.isfinite(s.t_off))
                if math.isfinite(s.t_off):
                    src[(b, k), "t_off"] = s.t_off
                pts = [s.position, *s.waypoints]
                src_wp[b, k, :len(pts)] = pts
                src_nwp[b, k] = len(pts)
            for k, o in enumerate(sc.obstacles):
                ob_wp[b, k, :len(o.waypoints)] = o.waypoints
                ob_nwp[b, k] = len(o.waypoints)
                ob[(b, k), "speed"], ob[(b, k), "radius"] = o.speed, o.radius
                ob_flag[(b, k), "used"] = 1
            if sh.n_robots:
                pos[b] = sc.robot_positions
                R = sc.voronoi.comm_radius
                comm[b] = [min(r, 1e150) for r in (R * sh.n_robots if len(R) == 1 else R)]
        q = self.sensor_positions
        ns = max(len(q), 1)
        qq = np.zeros((ns, 2))
        ij = np.zeros((ns, 2), dtype=np.int32)
        tt = np.zeros((ns, 2))
        if len(q):
            qq[:len(q)] = q
            ij[:len(q)], tt[:len(q)] = mobile.stencils(self.scenarios[0], q)
        order = engine.read_order(ij)
        engine.upload(st, *(t.a for t in tables.values()), src_wp, src_nwp, ob_wp, ob_nwp, qq, ij, tt, order,
                      pos, comm)
        self._restart(initial)

    def _restart(self, initial: dict | None = None):
        """What a step changes, set to t = 0: the moving sensors, the field,
        the cells and the ledger, the controller, the counters (after reset's
        upload, or after the warm-up, which changes nothing else)."""
        st, sh = self.st, self.shape
        if sh.moving_sensors:
            g = mobile.tables(self.scenarios[0], max(sh.n_sensors, 1), max(sh.n_sensor_groups, 1), sh.max_sensor_wp)
            mobile.upload(st, g["home"], g["group"], g["wp"], g["nwp"], g["par"], g["steer"])
        none = np.zeros((1, 1))
        initial = initial or {}
        for b, sc in enumerate(self.scenarios):
            ini = sc.initial
            if ini.type == "file" and b not in initial:
                initial[b] = load_initial_file(sc)
            kind = {"zero": engine.INITIAL_ZERO, "gaussian": engine.INITIAL_GAUSSIAN,
                    "file": engine.INITIAL_ARRAY}[ini.type]
            engine.fill_initial(st, b, kind, ini.amplitude, ini.center[0], ini.center[1], ini.sigma,
                                initial[b] if ini.type == "file" else none)
        engine.init_cells(st)
        if self.driver.hook is not None:
            self.driver.hook.restart()
        self.n = 0
        self.parity = 0
        self.rows: list[np.ndarray] = []  # chunks of (B, rows, columns)
        self.finished = False
        self.wall_time_s = 0.0

    # --- stepping -----------------------------------------------------------
    def advance(self, n_steps: int, observe_last: bool = False) -> np.ndarray:
        """Advance every member by n_steps control steps; returns their rows."""
        n_steps = min(n_steps, self.n_total - self.n)
        out = []
        while n_steps > 0 or (observe_last and not out):
            m = min(n_steps, self.chunk_steps)
            last = observe_last and m == n_steps
            t0 = time.perf_counter()
            self.driver.advance(self.n, m, self.parity, last)
            rows = np.empty((self.shape.B, m + int(last), self.st.series.shape[2]))
            engine.copy_rows(self.st, rows, m + int(last))
            self.wall_time_s += time.perf_counter() - t0
            self.n += m
            self.parity = (self.parity + m * self.shape.substeps) % 2
            self._check_overflow()
            out.append(rows)
            n_steps -= m
        rows = np.concatenate(out, axis=1) if out else np.zeros((self.shape.B, 0, self.st.series.shape[2]))
        self.rows.append(rows)
        return rows

    def observe(self) -> np.ndarray:
        """Items 1-4 of docs/model.md §11 at the current step without advancing:
        readings, the cell update when one is due, release rates, and the
        row (returned, (B, columns); not added to the series)."""
        st = self.st
        self.driver.observe(self.n, self.parity)
        rows = np.empty((self.shape.B, 1, st.series.shape[2]))
        engine.copy_rows(st, rows, 1)
        return rows[:, 0]

    def set_robot_positions(self, pos: np.ndarray) -> None:
        """Place the robots, (B, n_robots, 2), e.g. for a pure Lloyd iteration."""
        full = fields.to_numpy(self.st.pos)
        full[:, :self.shape.n_robots] = pos
        fields.from_numpy(self.st.pos, full)

    def _warm_up(self):
        """Compile the kernels: the driver's (its warm-up, which may change
        the state: the caller sets it up again), the row copy, and the
        read-backs an advance makes."""
        t0 = time.perf_counter()
        st = self.st
        self.driver.warm_up(self.parity)
        engine.copy_rows(st, np.empty((self.shape.B, 1, st.series.shape[2])), 0)
        if self.shape.gabriel:
            self._check_overflow()
        ti.sync()
        self.compile_time_s = time.perf_counter() - t0

    def _check_overflow(self):
        if not self.shape.gabriel:
            return
        flags = fields.to_numpy(self.st.overflow)
        for b, f in enumerate(flags):
            if f:
                sc = self.scenarios[b]
                what = []
                if f & I.Overflow.NEIGHBOURS:
                    what.append(f"a robot has more than voronoi.max_neighbours = {self.shape.max_neighbours} "
                                "Gabriel neighbours")
                if f & I.Overflow.OVERLAP:
                    what.append(f"a sensor lies in more than voronoi.max_overlap = {self.shape.max_overlap} cells")
                raise SimulationError(f"{sc.source_file or sc.name}: {' and '.join(what)} at t = "
                                      f"{self.n * sc.time.dt:g} s; raise that bound in [voronoi]")

    def run(self, trackers=(), restore=None) -> "Simulation":
        """The whole run: T/dt steps and the final row, trackers notified.
        restore: called after the trackers are initialized and before the
        first step (a resumed run loads its checkpoint there)."""
        trackers = list(trackers)
        for tr in trackers:
            tr.initialize(self)
        if restore is not None:
            restore()
        stops = sorted({n for tr in trackers for n in tr.stops(self.n_total)} | {self.n_total})
        t0 = time.perf_counter()
        for stop in stops:
            if stop <= self.n:
                continue
            self.advance(stop - self.n, observe_last=stop == self.n_total)
            for tr in trackers:
                tr.handle(self)
        self.finished = True
        self.elapsed_s = time.perf_counter() - t0
        for tr in trackers:
            tr.finalize(self)
        return self

    # --- views (copies to NumPy; never on the hot path) ---------------------
    def series(self, b: int = 0) -> np.ndarray:
        """All rows so far of member b, (rows, columns)."""
        if not self.rows:
            return np.zeros((0, self.st.series.shape[2]))
        return np.concatenate([r[b] for r in self.rows], axis=0)

    def field(self, b: int = 0, dtype=np.float64) -> np.ndarray:
        """rho of member b now, (nx, ny), index [i, j] = node (i*hx, j*hy);
        copies that member only. dtype None: the run's precision (no copy)."""
        out = np.empty((self.shape.nx, self.shape.ny), dtype=_np_real())
        engine.copy_member_field(self.st.rho, b, self.parity, out)
        return out if dtype is None or out.dtype == dtype else out.astype(dtype)

    def fields(self) -> np.ndarray:
        """rho of every member now, (B, nx, ny), member by member (a whole-field
        read-back of a large batch overflows a Vulkan dispatch)."""
        return np.stack([self.field(b) for b in range(self.shape.B)])

    def robots(self) -> dict:
        n = self.shape.n_robots
        return {"pos": fields.to_numpy(self.st.pos)[:, :n], "vel": fields.to_numpy(self.st.vel)[:, :n],
                "centroid": fields.to_numpy(self.st.centroid)[:, :n], "release": fields.to_numpy(self.st.release)[:, :n]}

    def readings(self) -> np.ndarray:
        return fields.to_numpy(self.st.reading)[:, :self.shape.n_sensors].astype(np.float64)

    def labels(self) -> np.ndarray:
        return fields.to_numpy(self.st.label)[:, :self.shape.n_sensors]

    @property
    def t(self) -> float:
        return self.n * self.scenarios[0].time.dt


def _np_real():
    return np.float64 if current().precision == "f64" else np.float32
