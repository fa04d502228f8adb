"""The sequencer: a batch of scenarios advanced through docs/model.md §11.

``Simulation([sc_1, ..., sc_B])`` owns the Taichi fields of one batch (a
leading axis B on every per-scenario field) and advances all members in the
same kernel launches. ``run(trackers)`` is the time loop: it advances in
chunks that end wherever a tracker asked to look, and trackers (progress,
NaN check, snapshots, frames) do everything else.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass, replace

import numpy as np
import taichi as ti

from . import drivers, engine, mobile
from . import params as I
from .config import ConfigError, Scenario, fused_refusal
from .fields import Group
from .layouts import sensor_positions, sensor_stencil, sensors_move
from .runtime import cache as runtime_cache
from .runtime import current, on_gpu, real_dtype

SENSOR_BLOCK = 256


class SimulationError(RuntimeError):
    """The run went wrong (NaN, storage bound exceeded); the message says what to change."""


@dataclass(frozen=True)
class Shape:
    """Everything that fixes the size of the fields: equal across a batch."""

    B: int
    nx: int
    ny: int
    n_sensors: int
    n_robots: int
    n_sources: int
    max_src_wp: int
    n_obstacles: int
    max_ob_wp: int
    substeps: int
    gabriel: bool
    max_overlap: int
    max_neighbours: int
    chunk_rows: int
    precision: str
    sensors_on_nodes: bool  # every sensor on a grid node: readings need no interpolation
    noisy: bool  # some member has sensor noise
    moving_sensors: bool = False  # some sensor group moves (taichi_mas/mobile.py)
    n_sensor_groups: int = 0
    max_sensor_wp: int = 1  # the longest group path: its start and waypoints


# Fields are compiled into kernels, so a new set of fields means new
# compilation; batches of the same shape reuse one set per process.
def _states() -> dict:
    return runtime_cache("states")


class State:
    """The fields of one batch, structure of arrays, sizes as attributes."""

    @staticmethod
    def specs(sh: Shape) -> dict[str, tuple[str, tuple[int, ...]]]:
        """name -> (dtype, shape) of every field: "real" is the run's
        precision. The one list that both allocates (__init__) and budgets
        (taichi_mas.budget) the fields."""
        B = sh.B
        one = lambda n: max(n, 1)  # noqa: E731  (Taichi fields need non-zero sizes)
        ns, nr = one(sh.n_sensors), one(sh.n_robots)
        nm, ng = (ns, one(sh.n_sensor_groups)) if sh.moving_sensors else (1, 1)
        mo = sh.max_overlap if sh.gabriel else 1
        mn = sh.max_neighbours if sh.gabriel else 1
        n_blocks = max(1, math.ceil(sh.n_sensors / SENSOR_BLOCK))
        return {
            "rho": ("real", (B, 2, sh.nx, sh.ny)),
            # struct fields (params.STRUCTS): the last axis is the struct's width
            "par": ("f64", (B, I.width(I.REAL))),
            "ipar": ("i32", (B, I.width(I.INT))),
            "src": ("f64", (B, one(sh.n_sources), I.width(I.SOURCE))),
            "src_flag": ("i32", (B, one(sh.n_sources), I.width(I.SOURCE_FLAG))),
            "src_wp": ("f64", (B, one(sh.n_sources), one(sh.max_src_wp), 2)),
            "src_nwp": ("i32", (B, one(sh.n_sources))),
            "ob_wp": ("f64", (B, one(sh.n_obstacles), one(sh.max_ob_wp), 2)),
            "ob_nwp": ("i32", (B, one(sh.n_obstacles))),
            "ob": ("f64", (B, one(sh.n_obstacles), I.width(I.OBSTACLE))),
            "ob_flag": ("i32", (B, one(sh.n_obstacles), I.width(I.OBSTACLE_FLAG))),
            "bc": ("f64", (B, len(I.SIDES), max(sh.nx, sh.ny), I.width(I.BOUNDARY))),  # per node along a side
            "sensor_q": ("f64", (ns, 2)),
            "sensor_ij": ("i32", (ns, 2)),
            "sensor_t": ("f64", (ns, 2)),
            # moving sensors (mobile.py), one element each where none moves
            "sensor_group": ("i32", (nm,)),
            "sensor_home": ("f64", (nm, 2)),
            "sensor_v": ("f64", (nm, 2)),
            "sensor_goal": ("f64", (nm, 2)),
            "sensor_wp": ("f64", (1, ng, one(sh.max_sensor_wp), 2)),
            "sensor_nwp": ("i32", (1, ng)),
            "sensor_par": ("f64", (ng, 4)),
            "sensor_steer": ("i32", (ng,)),
            "reading": ("real", (B, ns)),
            "label": ("i32", (B, ns)),
            "pos": ("f64", (B, nr, 2)),
            "vel": ("f64", (B, nr, 2)),
            "centroid": ("f64", (B, nr, 2)),
            "release": ("f64", (B, nr)),
            "cell_acc": ("f64", (B, nr, 3)),
            "cell_count": ("i32", (B, nr)),
            "cell_sum": ("f64", (B, nr)),
            "cell_start": ("i32", (B, nr + 1)),
            "cell_fill": ("i32", (B, nr)),
            "comm_radius": ("f64", (B, nr)),
            "member": ("i32", (B, ns, mo)),
            "cell_members": ("i32", (B, ns * mo)),
            "n_member": ("i32", (B, ns)),
            "neighbour": ("i32", (B, nr, mn)),
            "n_neighbour": ("i32", (B, nr)),
            "poly": ("f64", (B, nr, 2, 4 + mn + 1, 2)),
            "n_vertex": ("i32", (B, nr)),
            "poly_side": ("i32", (B, nr)),
            "cell_radius": ("f64", (B, nr)),
            "overlap": ("f64", (B,)),
            "overflow": ("i32", (B,)),
            "block_acc": ("f64", (B, n_blocks, 4)),  # per sensor block: sum, safe, in 2+ cells, overdosed
            "row_acc": ("f64", (B, sh.nx)),
            # the ledger (docs/model.md §13): engine.L_* columns; per robot (released, this step's);
            # per row the boundary inflow of the step's substeps so far
            "ledger": ("f64", (B, 6)),
            "ledger_r": ("f64", (B, nr, 2)),
            "flux_row": ("f64", (B, sh.nx)),
            # the GPU driver's tree sums (engine.FAN): readings and safe counts, the mass
            "sensor_fan": ("f64", (B, engine.fan_storage(sh.n_sensors), 3)),
            "mass_fan": ("f64", (B, engine.fan_storage(sh.nx * sh.ny), 1)),
            "unavoidable_n": ("i32", (B,)),  # the robots whose collision this step was unavoidable
            "series": ("f64", (B, sh.chunk_rows + 1, engine.n_columns(sh.n_robots))),
        }

    def __init__(self, sh: Shape):
        types = {"real": real_dtype(), "f64": ti.f64, "i32": ti.i32}
        self.shape = sh
        self.owner = None  # the Simulation using these fields now (Simulation.st checks it)
        self.B, self.nx, self.ny = sh.B, sh.nx, sh.ny
        self.substeps = sh.substeps
        self.n_sensors, self.n_robots = sh.n_sensors, sh.n_robots
        self.n_sources, self.n_obstacles = sh.n_sources, sh.n_obstacles
        self.gabriel = sh.gabriel
        self.sensors_on_nodes = sh.sensors_on_nodes
        self.moving_sensors = sh.moving_sensors
        self.noisy = sh.noisy
        self.max_overlap, self.max_neighbours = sh.max_overlap, sh.max_neighbours
        self.block = SENSOR_BLOCK
        group = Group()
        for name, (dtype, shape) in self.specs(sh).items():
            if name in I.STRUCTS:
                decl, et = I.STRUCTS[name]
                setattr(self, name, group.struct(decl, et, shape[:-1]))
            else:
                setattr(self, name, group.field(types[dtype], shape))
        group.place()
        self.n_blocks = self.block_acc.shape[1]

    @classmethod
    def get(cls, sh: Shape) -> "State":
        st = _states().get(sh)
        if st is None:
            st = _states()[sh] = cls(sh)
        return st


# What the members of one batch must share, with the key a message names:
# what sizes the fields, and the run settings a batch takes from its first
# member. The one rule, for Simulation and for the sweep's grouping.
BATCH_RULE = {
    "grid.nx/ny": lambda s: (s.grid.nx, s.grid.ny),
    "time.dt": lambda s: s.time.dt,
    "time.T": lambda s: s.time.T,
    "substeps (time.substeps, or k, dt and the grid through the stability bound)": lambda s: s.substeps,
    "control.period": lambda s: s.control.period,
    "the sensor layout (sensors.*)": lambda s: hashlib.sha1(sensor_positions(s).tobytes() + json.dumps(
        [(g.steer, g.waypoints, g.speed, g.k_p, g.k_v, g.a_max) for g in s.sensors.groups]).encode()).hexdigest(),
    # moving sensors are re-sorted for the cell update when every member updates (binning.update_cells)
    "robots.t_react, where sensors move": lambda s: s.robots.t_react if sensors_move(s) else None,
    # a steered sensor goes where its own member's controller says: one member a batch
    "the very scenario, where a controller steers sensors (each such member runs alone)":
        lambda s: id(s) if any(g.steer == "controller" for g in s.sensors.groups) else None,
    "the robot count": lambda s: s.n_robots,
    "voronoi.model": lambda s: s.voronoi.model,
    "voronoi.max_overlap": lambda s: s.voronoi.max_overlap,
    "voronoi.max_neighbours": lambda s: s.voronoi.max_neighbours,
    "run.engine": lambda s: s.run.engine,
    "run.chunk_steps": lambda s: s.run.chunk_steps,
    "run.fuse_substeps": lambda s: s.run.fuse_substeps,
    "control.controller and control.params (one controller sees the whole batch)":
        lambda s: (s.control.controller, json.dumps(s.control.params, sort_keys=True)),  # hashable: a sweep groups by it
}


def batch_key(sc: Scenario) -> tuple:
    """Equal for two scenarios exactly when they can share a batch."""
    return tuple(f(sc) for f in BATCH_RULE.values())


def check_batch(scenarios: list[Scenario]) -> None:
    base = scenarios[0]
    for key, f in BATCH_RULE.items():
        want = f(base)
        for s in scenarios[1:]:
            if f(s) != want:
                raise ConfigError(f"members of one batch must share {key}: {base.name!r} and {s.name!r} differ "
                                  "(a sweep groups such members into separate batches)")


def batch_shape(scenarios: list[Scenario], chunk_rows: int) -> Shape:
    check_batch(scenarios)
    base = scenarios[0]
    return Shape(
        B=len(scenarios), nx=base.grid.nx, ny=base.grid.ny,
        n_sensors=len(sensor_positions(base)), n_robots=base.n_robots,
        n_sources=max(len(s.sources) for s in scenarios),
        max_src_wp=max([1 + len(x.waypoints) for s in scenarios for x in s.sources] or [1]),
        n_obstacles=max(len(s.obstacles) for s in scenarios),
        max_ob_wp=max([len(o.waypoints) for s in scenarios for o in s.obstacles] or [1]),
        substeps=base.substeps, gabriel=base.voronoi.model == "gabriel",
        max_overlap=min(base.voronoi.max_overlap, max(base.n_robots, 1)),
        max_neighbours=min(base.voronoi.max_neighbours, max(base.n_robots - 1, 1)),
        chunk_rows=chunk_rows, precision=current().precision,
        sensors_on_nodes=not sensors_move(base) and bool(np.all(sensor_stencil(base, sensor_positions(base))[1] == 0.0)),
        noisy=any(s.sensors.noise_std > 0 for s in scenarios), **mobile.shape_of(base))


def load_initial_file(sc: Scenario) -> np.ndarray:
    """initial.path, checked: shape (nx, ny), finite (the one host copy of a
    grid that a set-up makes: the file's own)."""
    from pathlib import Path

    nx, ny, ini = sc.grid.nx, sc.grid.ny, sc.initial
    path = Path(ini.path)
    if not path.is_absolute() and sc.source_file and not sc.source_file.startswith("<"):
        path = Path(sc.source_file).parent / path
    try:
        f = np.load(path)
    except (OSError, ValueError) as e:
        raise ConfigError(f"{sc.source_file}: initial.path = {ini.path!r}: cannot load ({e})") from None
    if f.shape != (nx, ny):
        raise ConfigError(f"{sc.source_file}: initial.path {ini.path!r} has shape {f.shape}; "
                          f"it must be (grid.nx, grid.ny) = ({nx}, {ny}), index [i, j] = node (i*hx, j*hy)")
    if not np.issubdtype(f.dtype, np.floating) and not np.issubdtype(f.dtype, np.integer):
        raise ConfigError(f"{sc.source_file}: initial.path {ini.path!r} holds {f.dtype} values; it must hold numbers")
    if not np.all(np.isfinite(f)):
        raise ConfigError(f"{sc.source_file}: initial.path {ini.path!r} holds NaN or inf values")
    return np.ascontiguousarray(f, dtype=np.float64)


def engine_for(sc: Scenario, name: str | None = None) -> str:
    """The driver of a run: run.engine (or name). "auto" picks, on a GPU arch,
    the GPU driver; on the CPU, the fused driver for small grids (which are
    launch-bound), else the parallel one."""
    name = name or sc.run.engine
    gpu_arch = on_gpu()
    if name == "fused" and (refusal := fused_refusal(sc)) is not None:  # validate refused the config's; a caller's too
        raise refusal
    if name == "auto" and (sc.control.controller or sensors_move(sc)):
        name = "gpu" if gpu_arch else "parallel"  # drivers that stop mid-step and move a batch's sensors
    if name == "auto":
        name = "gpu" if gpu_arch else ("fused" if sc.grid.nx * sc.grid.ny <= 128 * 128 else "parallel")
    elif gpu_arch and not drivers.DRIVERS[name].runs_on_gpu:
        raise ConfigError(f"{sc.source_file or sc.name}: run.engine = {name!r} is a CPU driver and does not run on "
                          f"{current().arch}; use run.engine = \"gpu\" or \"auto\" (--set run.engine=auto)",
                          key="run.engine")
    return name


def default_chunk_steps(sc: Scenario, B: int, engine_name: str) -> int:
    """Rows kept on the device between two copies to NumPy: a whole paper run
    per launch for small cases, within ~32 MB of rows; independent of T so
    that runs of any length share compiled kernels."""
    budget = max(1, 4_000_000 // (B * engine.n_columns(sc.n_robots)))
    return sc.run.chunk_steps or min(2500 if engine_name == "fused" else 100, budget)


class Simulation:
    """A batch of B scenarios (B = 1 for a single run)."""

    def __init__(self, scenarios: Scenario | list[Scenario], engine_name: str | None = None,
                 chunk_steps: int | None = None):
        if isinstance(scenarios, Scenario):
            scenarios = [scenarios]
        self.scenarios = list(scenarios)
        base = self.scenarios[0]
        self.n_total = base.n_steps
        self.engine = name = engine_for(base, engine_name)
        self.chunk_steps = max(1, chunk_steps or default_chunk_steps(base, len(self.scenarios), name))
        from .budget import estimate

        # before any field is allocated: the process itself is resident, and
        # so are the fields of a shape already built in it
        bud = estimate(self.scenarios, current().precision, render=False, engine=name, chunk_steps=self.chunk_steps)
        flags = dict(sensors_on_nodes=False, noisy=False)
        cached = any(replace(k, **flags) == bud.shape for k in _states())
        bud.without("process", *(("fields",) if cached else ())).refuse_if_too_big()
        self.shape = batch_shape(self.scenarios, self.chunk_steps)
        self._st = State.get(self.shape)
        self.driver = drivers.make(name, self)
        self.sensor_positions = sensor_positions(base)
        self.compile_time_s = 0.0
        self._compiled = False
        self.reset()

    @property
    def st(self) -> State:
        """The fields of this batch. Simulations of one shape share one set of
        fields (a new set means compiling every kernel again), so building a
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
    def reset(self):
        """Take over the fields and start again from t = 0."""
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
            ij[:len(q)], tt[:len(q)] = sensor_stencil(self.scenarios[0], q)
        engine.upload(st, *(t.a for t in tables.values()), src_wp, src_nwp, ob_wp, ob_nwp, qq, ij, tt, pos, comm)
        if sh.moving_sensors:
            g = mobile.tables(self.scenarios[0], ns, max(sh.n_sensor_groups, 1), sh.max_sensor_wp)
            mobile.upload(st, g["home"], g["group"], g["wp"], g["nwp"], g["par"], g["steer"])
        none = np.zeros((1, 1))
        for b, sc in enumerate(self.scenarios):
            ini = sc.initial
            kind = {"zero": engine.INITIAL_ZERO, "gaussian": engine.INITIAL_GAUSSIAN,
                    "file": engine.INITIAL_ARRAY}[ini.type]
            engine.fill_initial(st, b, kind, ini.amplitude, ini.center[0], ini.center[1], ini.sigma,
                                load_initial_file(sc) if ini.type == "file" else none)
        engine.init_cells(st)
        if getattr(self.driver, "hook", None) is not None:
            self.driver.hook.restart()
        self.n = 0
        self.parity = 0
        self.rows: list[np.ndarray] = []  # chunks of (B, rows, columns)
        self.finished = False
        self.wall_time_s = 0.0

    # --- stepping -----------------------------------------------------------
    def advance(self, n_steps: int, observe_last: bool = False) -> np.ndarray:
        """Advance every member by n_steps control steps; returns their rows."""
        if not self._compiled:
            self._warm_up()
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
        if not self._compiled:
            self._warm_up()
        st = self.st
        self.driver.observe(self.n, self.parity)
        rows = np.empty((self.shape.B, 1, st.series.shape[2]))
        engine.copy_rows(st, rows, 1)
        return rows[:, 0]

    def set_robot_positions(self, pos: np.ndarray) -> None:
        """Place the robots, (B, n_robots, 2), e.g. for a pure Lloyd iteration."""
        full = self.st.pos.to_numpy()
        full[:, :self.shape.n_robots] = pos
        self.st.pos.from_numpy(full)

    def _warm_up(self):
        """Compile the kernels (the driver's and the row copy) with calls that
        change no state that a step keeps."""
        t0 = time.perf_counter()
        st = self.st
        self.driver.warm_up(self.parity)
        engine.copy_rows(st, np.empty((self.shape.B, 1, st.series.shape[2])), 0)
        ti.sync()
        self.compile_time_s = time.perf_counter() - t0
        self._compiled = True

    def _check_overflow(self):
        if not self.shape.gabriel:
            return
        flags = self.st.overflow.to_numpy()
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
        return {"pos": self.st.pos.to_numpy()[:, :n], "vel": self.st.vel.to_numpy()[:, :n],
                "centroid": self.st.centroid.to_numpy()[:, :n], "release": self.st.release.to_numpy()[:, :n]}

    def readings(self) -> np.ndarray:
        return self.st.reading.to_numpy()[:, :self.shape.n_sensors].astype(np.float64)

    def labels(self) -> np.ndarray:
        return self.st.label.to_numpy()[:, :self.shape.n_sensors]

    @property
    def t(self) -> float:
        return self.n * self.scenarios[0].time.dt


def _np_real():
    return np.float64 if current().precision == "f64" else np.float32
