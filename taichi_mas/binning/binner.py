"""The Python side: the Binner that owns the grid, tile and list fields of
one State, and the entry points the parallel driver calls."""

import math
import weakref

import numpy as np
import taichi as ti

from .. import engine, params as I
from ..runtime import cache
from .grid import COMBINE_PARTS, GEOMETRY, GRID, SUP_SLOTS, TILE_SLOTS, tile_split
from .kernels import assign, cell_sums, prepare, sensor_box, sort_sensors


# --- Python side -------------------------------------------------------------------

@ti.kernel
def _set_grid(bn: ti.template(), geo: ti.types.ndarray(), grid: ti.types.ndarray()):
    I.load(bn.geo, geo, GEOMETRY)
    I.load(bn.grid, grid, GRID)


class Candidates:
    """The tiles' robot lists: TILE_SLOTS fixed slots per tile, then per
    member a shared part for longer lists; and per member a part for the
    Gabriel lists (a member's update never touches another's lists).
    Replaced, never resized, when an update needs more room (kernels compile
    once per such object). Capacities are per member."""

    def __init__(self, B: int, n_tiles: int, shared_capacity: int, gabriel_capacity: int, gabriel: bool):
        self.fixed = B * n_tiles * TILE_SLOTS
        self.shared_capacity = max(shared_capacity, 1)
        self.gabriel_capacity = max(gabriel_capacity, 1)
        self.cand = ti.field(ti.i32, shape=self.fixed + B * self.shared_capacity)
        self.gcand = ti.field(ti.i32, shape=B * self.gabriel_capacity)
        # per entry of the lists that index a tile's partial sums (the
        # Gabriel lists with Gabriel cells, else the nearest-robot lists):
        # its tile's mass and moments (or reading sum) and count for that
        # robot, written by the tile's own thread only
        n_acc = self.gcand.shape[0] if gabriel else self.cand.shape[0]
        self.acc = ti.field(ti.f64, shape=(n_acc, 3))
        self.cnt = ti.field(ti.i32, shape=n_acc)


class Binner:
    """The grid, tile and list fields of one :class:`simulation.State`."""

    def __init__(self, st):
        B, R = st.B, max(st.n_robots, 1)
        self.split = sx, sy = tile_split(st.n_sensors, st.n_robots)
        self.n_cells = G = R  # cells_x * cells_y <= G
        self.n_tiles = T = G * sx * sy
        f64, i32 = ti.f64, ti.i32
        self.due = ti.field(i32, shape=B)
        self.box_part = ti.field(f64, shape=(st.n_blocks, 4))
        self.box = ti.field(f64, shape=4)  # x0, x1, y0, y1 of the sensors
        self.geo = I.struct_type(GEOMETRY, f64).field(shape=1)
        self.grid = I.struct_type(GRID, i32).field(shape=1)
        self.sstart = ti.field(i32, shape=T + 1)
        self.sfill = ti.field(i32, shape=T)
        self.sperm = ti.field(i32, shape=max(st.n_sensors, 1))
        self.cell_used = ti.field(i32, shape=G)
        self.pad = ti.field(f64, shape=B)
        self.rstart = ti.field(i32, shape=(B, G + 1))
        self.rfill = ti.field(i32, shape=(B, G))
        self.rlist = ti.field(i32, shape=(B, R))
        self.rcell = ti.field(i32, shape=(B, R))
        self.sup = ti.field(i32, shape=B * G * SUP_SLOTS)
        self.sup_len = ti.field(i32, shape=B * G)
        self.clen = ti.field(i32, shape=B * T)
        self.cstart = ti.field(i32, shape=B * T)
        g = B * T if st.gabriel else 1
        self.gcount = ti.field(i32, shape=g)
        self.gstart = ti.field(i32, shape=g)
        self.glen = ti.field(i32, shape=g)
        self.gfill = ti.field(i32, shape=g)
        self.totals = ti.field(i32, shape=(B, 2))  # per member: shared part used, Gabriel lists' length
        self.tover = ti.field(i32, shape=B * T)
        self.cpart = ti.field(f64, shape=(B * COMBINE_PARTS, R, 4))  # per band: mass, moments, count
        self.opart = ti.field(i32, shape=B * COMBINE_PARTS)
        self.cs = Candidates(B, T, T, 8 * T if st.gabriel else 1, st.gabriel)
        self.owner = None
        self.timing = None
        self.refresh(st)

    def refresh(self, st) -> None:
        """Re-read the sensor layout (grid, tiles, sensor order) and the
        member tables of st."""
        sensor_box(st, self)
        x0, x1, y0, y1 = (float(v) for v in self.box.to_numpy())
        # the domain too: robots are clamped into it, so they bin inside the grid
        x0, y0 = min(x0, 0.0), min(y0, 0.0)
        x1, y1 = max(x1, float(st.par.lx.to_numpy().max())), max(y1, float(st.par.ly.to_numpy().max()))
        W, H, G, (sx, sy) = x1 - x0, y1 - y0, self.n_cells, self.split
        if W > 0 and H > 0:
            gnx = min(G, max(1, round(math.sqrt(G * W / H))))
            gny = max(1, G // gnx)
        else:
            gnx, gny = (G, 1) if W > 0 else (1, G if H > 0 else 1)
        cwx = W / gnx if W > 0 else (H / gny if H > 0 else 1.0)
        cwy = H / gny if H > 0 else cwx
        scale = max(abs(x0), abs(x1), abs(y0), abs(y1))
        geo, grid = I.Table(GEOMETRY, (1,), np.float64), I.Table(GRID, (1,), np.int32)
        for name, v in zip(("x0", "y0", "cell_wx", "cell_wy", "tile_wx", "tile_wy", "scale"),
                           (x0, y0, cwx, cwy, cwx / sx, cwy / sy, scale)):
            geo[0, name] = v
        for name, v in zip(("cells_x", "cells_y", "split_x", "split_y", "tiles_x", "tiles_y"),
                           (gnx, gny, sx, sy, gnx * sx, gny * sy)):
            grid[0, name] = v
        _set_grid(self, geo.a, grid.a)
        sort_sensors(st, self)
        owner = getattr(st, "owner", None)
        self.owner = weakref.ref(owner) if owner is not None else None
        self.timing = engine.control_schedule(st) if owner is not None else None

    def due_any(self, st, n: int) -> bool:
        """engine.control_due for some member (the kernels decide per member)."""
        return engine.due_any(self.timing if self.timing is not None else engine.control_schedule(st), n)

    def current_for(self, st) -> bool:
        """Still describes st: the same owning Simulation (or, for a State
        used without one, until :func:`refresh`)."""
        owner = getattr(st, "owner", None)
        if owner is None:
            return self.owner is None
        return self.owner is not None and self.owner() is owner


def _binners() -> "weakref.WeakKeyDictionary":
    """State -> its Binner, for this Taichi runtime (runtime.cache)."""
    return cache("binners", weakref.WeakKeyDictionary)


def binner(st) -> Binner:
    """The Binner of st, re-reading the sensor layout when a new Simulation
    owns st (a State is shared by every Simulation of its shape)."""
    bn = _binners().get(st)
    if bn is None:
        bn = _binners()[st] = Binner(st)
    elif not bn.current_for(st):
        bn.refresh(st)
    return bn


def refresh(st) -> None:
    """Call after writing st.sensor_q, st.par or st.ipar outside a Simulation."""
    binner(st).refresh(st)


def lloyd_step(st, n: int) -> None:
    """docs/model.md §11 item 2 for the members due at step n: labels (or Gabriel
    cells), cell masses, counts and centroids."""
    bn = binner(st)
    while True:
        prepare(st, bn, bn.cs, n)
        shared, gab = (int(v) for v in bn.totals.to_numpy().max(axis=0))
        cs = bn.cs
        if shared <= cs.shared_capacity and gab <= cs.gabriel_capacity:
            break
        # rare (robots clustered far below the cell size): more room, and again
        bn.cs = Candidates(st.B, bn.n_tiles, max(shared, cs.shared_capacity) * 2,
                           max(gab, cs.gabriel_capacity) * 2 if st.gabriel else 1, st.gabriel)
    assign(st, bn, bn.cs)


def update_cells(st, n: int) -> None:
    """engine.cells_parallel(st, n), through the binned kernels."""
    if st.n_robots == 0 or st.n_sensors == 0:
        engine.cells_parallel(st, n)  # nothing to bin; the plain kernel is exact and cheap here
        return
    bn = binner(st)
    if bn.due_any(st, n):
        if st.moving_sensors:  # tiles and sensor order for where the sensors are now (every member is due:
            bn.refresh(st)     # simulation.BATCH_RULE gives a batch with moving sensors one t_react)
        lloyd_step(st, n)
    cell_sums(st, bn, bn.cs)


def warm_up(st) -> None:
    """Compile the kernels with step -1 (no member due): only the cell sums
    are recomputed, as engine.cells_parallel(st, -1) does."""
    if st.n_robots == 0 or st.n_sensors == 0:
        engine.cells_parallel(st, -1)
        return
    bn = binner(st)
    prepare(st, bn, bn.cs, -1)
    assign(st, bn, bn.cs)
    cell_sums(st, bn, bn.cs)
