"""The Python side: the Binner that owns the grid, tile and list fields of
one State, and the entry points the parallel driver calls."""

import math
import weakref

import numpy as np
import taichi as ti

from .. import engine, params as I
from ..fields import DTYPES, SCRATCH, STATE, Spec, spec_bytes
from ..state import n_blocks
from ..runtime import cache
from .grid import COMBINE_PARTS, GEOMETRY, GRID, SUP_SLOTS, TILE_SLOTS, tile_split
from .kernels import assign, cell_sums, prepare, sensor_box, sort_sensors


# --- Python side -------------------------------------------------------------------

def allocate(obj, specs: dict) -> None:
    """A field of each spec as an attribute of obj, each placed by itself
    (ti.field(shape=...)), as the binner's kernels were compiled for."""
    for name, sp in specs.items():
        setattr(obj, name, ti.field(DTYPES[sp.dtype], shape=sp.shape))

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
        allocate(self, self.specs(B, n_tiles, shared_capacity, gabriel_capacity, gabriel))

    @staticmethod
    def specs(B: int, n_tiles: int, shared_capacity: int, gabriel_capacity: int, gabriel: bool) -> dict[str, Spec]:
        n_cand = B * n_tiles * TILE_SLOTS + B * max(shared_capacity, 1)
        n_gcand = B * max(gabriel_capacity, 1)
        # per entry of the lists that index a tile's partial sums (the
        # Gabriel lists with Gabriel cells, else the nearest-robot lists):
        # its tile's mass and moments (or reading sum) and count for that
        # robot, written by the tile's own thread only
        n_acc = n_gcand if gabriel else n_cand
        return {"cand": Spec("i32", (n_cand,), STATE), "gcand": Spec("i32", (n_gcand,), STATE),
                "acc": Spec("f64", (n_acc, 3), SCRATCH), "cnt": Spec("i32", (n_acc,), SCRATCH)}


class Binner:
    """The grid, tile and list fields of one :class:`simulation.State`."""

    def __init__(self, st):
        self.split = tile_split(st.n_sensors, st.n_robots)
        self.n_cells = max(st.n_robots, 1)  # cells_x * cells_y <= n_cells
        self.n_tiles = self.n_cells * self.split[0] * self.split[1]
        allocate(self, self.specs(st.shape))
        self.geo = I.struct_type(GEOMETRY, ti.f64).field(shape=1)
        self.grid = I.struct_type(GRID, ti.i32).field(shape=1)
        self.cs = Candidates(*self.first_lists(st.shape))
        self.owner = None
        self.timing = None
        self.refresh(st)

    @staticmethod
    def specs(sh) -> dict[str, Spec]:
        """The plain fields of the grid, the tiles and the robots' lists
        (besides them the GEOMETRY and GRID structs and the Candidates)."""
        B, R = sh.B, max(sh.n_robots, 1)
        sx, sy = tile_split(sh.n_sensors, sh.n_robots)
        G = R
        T = G * sx * sy
        g = B * T if sh.gabriel else 1
        i32 = lambda *shape: Spec("i32", shape, STATE)  # noqa: E731
        f64 = lambda *shape: Spec("f64", shape, STATE)  # noqa: E731
        return {
            "due": i32(B), "box_part": f64(n_blocks(sh), 4), "box": f64(4),  # x0, x1, y0, y1 of the sensors
            "sstart": i32(T + 1), "sfill": i32(T), "sperm": i32(max(sh.n_sensors, 1)), "cell_used": i32(G),
            "pad": f64(B), "rstart": i32(B, G + 1), "rfill": i32(B, G), "rlist": i32(B, R), "rcell": i32(B, R),
            "sup": i32(B * G * SUP_SLOTS), "sup_len": i32(B * G), "clen": i32(B * T), "cstart": i32(B * T),
            "gcount": i32(g), "gstart": i32(g), "glen": i32(g), "gfill": i32(g),
            "totals": i32(B, 2),  # per member: shared part used, Gabriel lists' length
            "tover": i32(B * T),
            "cpart": f64(B * COMBINE_PARTS, R, 4),  # per band: mass, moments, count
            "opart": i32(B * COMBINE_PARTS),
        }

    @staticmethod
    def first_lists(sh) -> tuple:
        """Candidates' arguments before any update asked for more room."""
        sx, sy = tile_split(sh.n_sensors, sh.n_robots)
        T = max(sh.n_robots, 1) * sx * sy
        return sh.B, T, T, 8 * T if sh.gabriel else 1, sh.gabriel

    @staticmethod
    def bytes(sh) -> int:
        """What a new Binner holds: its fields, its two structs and its first lists."""
        structs = 8 * len(GEOMETRY) + 4 * len(GRID)
        return spec_bytes(Binner.specs(sh), "f64") + structs + spec_bytes(Candidates.specs(*Binner.first_lists(sh)), "f64")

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
