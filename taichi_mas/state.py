"""The state of a batch: what sizes its fields (:class:`Shape`), the fields
themselves (:class:`State`, allocated from one table of specs that the
memory budget and checkpoints read too), and the rule of what the members
of one batch must share (:data:`BATCH_RULE`)."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, replace

import numpy as np
import taichi as ti

from . import engine, mobile, params as I
from .config import Scenario
from .errors import ConfigError
from .fields import INFO, SCRATCH, STATE, Group, Spec
from .layouts import sensor_count, sensor_positions, sensors_move
from .runtime import cache as runtime_cache, current, real_dtype


SENSOR_BLOCK = 256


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
def states() -> dict:
    return runtime_cache("states")


class State:
    """The fields of one batch, structure of arrays, sizes as attributes: the
    model's own (:meth:`specs`) and the scratch of the driver that runs it."""

    @staticmethod
    def specs(sh: Shape) -> dict[str, Spec]:
        """name -> Spec of every field a batch has whatever its driver."""
        B = sh.B
        one = lambda n: max(n, 1)  # noqa: E731  (Taichi fields need non-zero sizes)
        ns, nr = one(sh.n_sensors), one(sh.n_robots)
        nm, ng = (ns, one(sh.n_sensor_groups)) if sh.moving_sensors else (1, 1)
        mo = sh.max_overlap if sh.gabriel else 1
        mn = sh.max_neighbours if sh.gabriel else 1
        return {
            "rho": Spec("real", (B, 2, sh.nx, sh.ny), STATE),
            # struct fields (params.STRUCTS): the last axis is the struct's width
            "par": Spec("f64", (B, I.width(I.REAL)), INFO),
            "ipar": Spec("i32", (B, I.width(I.INT)), INFO),
            "src": Spec("f64", (B, one(sh.n_sources), I.width(I.SOURCE)), INFO),
            "src_flag": Spec("i32", (B, one(sh.n_sources), I.width(I.SOURCE_FLAG)), INFO),
            "src_wp": Spec("f64", (B, one(sh.n_sources), one(sh.max_src_wp), 2), INFO),
            "src_nwp": Spec("i32", (B, one(sh.n_sources)), INFO),
            "ob_wp": Spec("f64", (B, one(sh.n_obstacles), one(sh.max_ob_wp), 2), INFO),
            "ob_nwp": Spec("i32", (B, one(sh.n_obstacles)), INFO),
            "ob": Spec("f64", (B, one(sh.n_obstacles), I.width(I.OBSTACLE)), INFO),
            "ob_flag": Spec("i32", (B, one(sh.n_obstacles), I.width(I.OBSTACLE_FLAG)), INFO),
            "bc": Spec("f64", (B, len(I.SIDES), max(sh.nx, sh.ny), I.width(I.BOUNDARY)), INFO),  # per node along a side
            "sensor_q": Spec("f64", (ns, 2), STATE),
            "sensor_ij": Spec("i32", (ns, 2), STATE),
            "sensor_t": Spec("f64", (ns, 2), STATE),
            # the sensors by tiles of the field, then by node (engine.read_order),
            # as placed at t = 0: the parallel driver reads them in this order
            "read_order": Spec("i32", (ns,), INFO),
            # moving sensors (mobile.py), one element each where none moves
            "sensor_group": Spec("i32", (nm,), INFO),
            "sensor_home": Spec("f64", (nm, 2), INFO),
            "sensor_v": Spec("f64", (nm, 2), STATE),
            "sensor_goal": Spec("f64", (nm, 2), STATE),
            "sensor_wp": Spec("f64", (1, ng, one(sh.max_sensor_wp), 2), INFO),
            "sensor_nwp": Spec("i32", (1, ng), INFO),
            "sensor_par": Spec("f64", (ng, 4), INFO),
            "sensor_steer": Spec("i32", (ng,), INFO),
            "reading": Spec("real", (B, ns), STATE),
            "label": Spec("i32", (B, ns), STATE),
            "pos": Spec("f64", (B, nr, 2), STATE),
            "vel": Spec("f64", (B, nr, 2), STATE),
            "centroid": Spec("f64", (B, nr, 2), STATE),
            "release": Spec("f64", (B, nr), STATE),
            "cell_acc": Spec("f64", (B, nr, 3), STATE),
            "cell_count": Spec("i32", (B, nr), STATE),
            "cell_sum": Spec("f64", (B, nr), STATE),
            "cell_start": Spec("i32", (B, nr + 1), STATE),
            "cell_fill": Spec("i32", (B, nr), STATE),
            "comm_radius": Spec("f64", (B, nr), INFO),
            "member": Spec("i32", (B, ns, mo), STATE),
            "cell_members": Spec("i32", (B, ns * mo), STATE),
            "n_member": Spec("i32", (B, ns), STATE),
            "neighbour": Spec("i32", (B, nr, mn), STATE),
            "n_neighbour": Spec("i32", (B, nr), STATE),
            "poly": Spec("f64", (B, nr, 2, 4 + mn + 1, 2), STATE),
            "n_vertex": Spec("i32", (B, nr), STATE),
            "poly_side": Spec("i32", (B, nr), STATE),
            "cell_radius": Spec("f64", (B, nr), STATE),
            "overlap": Spec("f64", (B,), STATE),
            "overflow": Spec("i32", (B,), STATE),
            # the ledger (docs/model.md §13), its columns engine.L_*
            "ledger": Spec("f64", (B, 3), STATE),  # the books through the last step
            "ledger_step": Spec("f64", (B, 3), SCRATCH),  # the step's terms, from record to close_step
            "released": Spec("f64", (B, nr), STATE),  # each robot's release so far
            "released_step": Spec("f64", (B, nr), SCRATCH),  # and this step's
            "series": Spec("f64", (B, sh.chunk_rows + 1, engine.n_columns(sh.n_robots)), SCRATCH),
        }

    def __init__(self, sh: Shape, scratch: dict[str, Spec]):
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
        self.n_blocks = n_blocks(sh)
        self.spec = {**self.specs(sh), **scratch}
        group = Group()
        for name, sp in self.spec.items():
            if name in I.STRUCTS:
                decl, et = I.STRUCTS[name]
                setattr(self, name, group.struct(decl, et, sp.shape[:-1]))
            else:
                setattr(self, name, group.field(types[sp.dtype], sp.shape))
        group.place()

    def saved_fields(self) -> dict:
        """name -> field, for what a checkpoint holds (saved_specs)."""
        return {name: getattr(self, name) for name in saved_specs(self.spec)}

    @classmethod
    def get(cls, sh: Shape, driver) -> "State":
        """The fields of shape sh with the scratch of this driver class, made
        once per process (a new set of fields compiles every kernel again)."""
        key = (sh, driver.name)
        st = states().get(key)
        if st is None:
            st = states()[key] = cls(sh, driver.scratch_specs(sh))
        return st


def saved_specs(specs: dict[str, Spec]) -> dict[str, Spec]:
    """The fields a checkpoint holds: the plain info and state fields (the
    struct fields, the per-member tables, are set up from the config again)."""
    return {k: sp for k, sp in specs.items() if sp.kind in (INFO, STATE) and k not in I.STRUCTS}


def n_blocks(sh: Shape) -> int:
    """The sensor blocks of SENSOR_BLOCK sensors that the parallel driver reads a thread each."""
    return max(1, math.ceil(sh.n_sensors / SENSOR_BLOCK))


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


def sized_shape(scenarios: list[Scenario], chunk_rows: int, precision: str) -> Shape:
    """The shape from the configs' counts alone, without building a sensor
    (what the memory budget sizes): the flags that need the sensors' places
    (sensors_on_nodes) or the members' noise are False."""
    base = scenarios[0]
    return Shape(
        B=len(scenarios), nx=base.grid.nx, ny=base.grid.ny,
        n_sensors=sensor_count(base), n_robots=base.n_robots,
        n_sources=max(len(s.sources) for s in scenarios),
        max_src_wp=max([1 + len(x.waypoints) for s in scenarios for x in s.sources] or [1]),
        n_obstacles=max(len(s.obstacles) for s in scenarios),
        max_ob_wp=max([len(o.waypoints) for s in scenarios for o in s.obstacles] or [1]),
        substeps=base.substeps, gabriel=base.voronoi.model == "gabriel",
        max_overlap=min(base.voronoi.max_overlap, max(base.n_robots, 1)),
        max_neighbours=min(base.voronoi.max_neighbours, max(base.n_robots - 1, 1)),
        chunk_rows=chunk_rows, precision=precision, sensors_on_nodes=False, noisy=False, **mobile.shape_of(base))


def batch_shape(scenarios: list[Scenario], chunk_rows: int) -> Shape:
    """The shape of a batch's fields (the members checked against BATCH_RULE first)."""
    check_batch(scenarios)
    base = scenarios[0]
    on_nodes = not sensors_move(base) and bool(np.all(mobile.stencils(base, sensor_positions(base))[1] == 0.0))
    return replace(sized_shape(scenarios, chunk_rows, current().precision), sensors_on_nodes=on_nodes,
                   noisy=any(s.sensors.noise_std > 0 for s in scenarios))
