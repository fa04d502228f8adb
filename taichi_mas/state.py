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
from .fields import Group
from .layouts import sensor_count, sensor_positions, sensor_stencil, sensors_move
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
        st = states().get(sh)
        if st is None:
            st = states()[sh] = cls(sh)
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
    on_nodes = not sensors_move(base) and bool(np.all(sensor_stencil(base, sensor_positions(base))[1] == 0.0))
    return replace(sized_shape(scenarios, chunk_rows, current().precision), sensors_on_nodes=on_nodes,
                   noisy=any(s.sensors.noise_std > 0 for s in scenarios))
