"""The GPU driver: one control step as a few short launches, each parallel
over (member, node), (member, sensor), (member, robot) or blocks of FAN of
them, with every sum in a fixed order and no float atomics, so a GPU run repeats
itself and compiles on Vulkan (whose 64-bit atomics spirv-val rejects). The
phases of a step (taichi_mas/step.py) run as the parallel driver runs them
(drivers/parallel.py); this class replaces the launches of five of them:

- read: the sensors, a thread each, and the readings, safe and overdosed
  counts as tree sums of fan-in engine.FAN (:func:`read_sensors`);
- update_cells: when due, the cells (:func:`sort_cells`: labels or Gabriel
  cells per (member, sensor), the (cell, sensor) pairs sorted by cell with a
  stable radix sort, prims.py); every step each cell's reading sum and,
  where due, its moments and centroid, as range sums over a tree of the
  sorted pairs (:func:`cell_sums`);
- record: the release rates, a thread per robot, the mass as a tree sum
  over the nodes, and the row of step n (:func:`record`);
- advance_field: the field's substeps, a thread per node, then the point
  sources and the actuators (:func:`substep`): where a member has more than
  FAN of them, their bilinear shares sorted by node and each node's added in
  point order, so that for the same rates and places the splat is the
  serial one's (engine.add_points) to the bit;
- close_step: the ledger's terms of the step, as tree sums (:func:`close_step`).

It keeps the parallel driver's control (the controller hook) and move (the
robots and obstacles, a thread each: :func:`engine.robots_parallel`).

The cell sums and the sensor sum and the mass are grouped differently from
the fused driver's serial sums (a tree, not a row), which moves them by
round-off. Runs on any arch (the CPU too, which is how the tests check it
without a GPU); where the arch is a GPU, ``run.engine = "auto"`` picks it
(drivers.choose).
"""


import weakref

import taichi as ti

from .. import cells, diffusion, engine, runtime, vulkan
from ..engine import FAN, fan_levels
from ..errors import SimulationError
from ..fields import SCRATCH, STATE, Group, Spec, plain_fields, spec_bytes
from ..motion import vec2
from ..runtime import cache, static_loop_cap
from ..step import At
from . import prims
from .parallel import row_inflow_specs, ParallelDriver


class GPUFields:
    """The fields of this driver's sorts and cell sums for one State:

    - ``cells``: a Sorter of the (cell, sensor) pairs, S of them (exact
      cells) or S x max_overlap (Gabriel, the unused slots keyed R, past
      every cell); ``tree``: per sorted pair its reading, phi and phi q,
      and their tree sums; ``parts``: each cell's range-sum pieces;
      ``over``: the tree sum of the sensors in more than one cell;
    - ``actuators`` / ``sources``: the points' corner shares sorted by node:
      the sources where there are more than FAN of them, the actuators
      where sources and actuators are more than FAN together (else each
      member adds its at most FAN points one after the other, as many as a
      thread adds in a tree sum).
    """

    def __init__(self, st):
        sh = st.shape
        g = Group()
        self.cells = prims.Sorter(g, *self._cells(sh))
        for name, f in g.from_specs(self.own_specs(sh)).items():
            setattr(self, name, f)
        node_bits = self._node_bits(sh)
        R = sh.n_robots
        self.actuators = Points(g, sh.B, sh.n_sources, R, node_bits) if sorts_actuators(sh.n_sources, R) else None
        self.sources = Points(g, sh.B, 0, sh.n_sources, node_bits) if sh.n_sources > engine.FAN else None
        self.sorted_actuators = self.actuators is not None  # flags for the kernels' ti.static
        self.sorted_sources = self.sources is not None
        g.place()

    @staticmethod
    def _cells(sh) -> tuple[int, int, int]:
        """(B, pairs, key bits) of the cells' sort."""
        return sh.B, max(sh.n_sensors * (sh.max_overlap if sh.gabriel else 1), 1), max(sh.n_robots, 1).bit_length()

    @staticmethod
    def _node_bits(sh) -> int:
        return (sh.nx * sh.ny).bit_length()  # node keys 0 .. nx ny - 1, nx ny for "no share"

    @staticmethod
    def own_specs(sh) -> dict[str, Spec]:
        """The tree and range sums beside the sorts."""
        B, S, R = sh.B, sh.n_sensors, sh.n_robots
        n = GPUFields._cells(sh)[1]
        K = max(sh.n_sources + R, 1)  # the ledger's terms per point (source in, released, dropped), their tree
        return {"tree": Spec("f64", (B, prims.tree_storage(n, True), 4), STATE),
                "parts": Spec("f64", (B, max(R, 1), prims.range_parts(n), 4), SCRATCH),
                "over": Spec("f64", (B, prims.tree_storage(max(S, 1), False), 1), SCRATCH),
                "points": Spec("f64", (B, prims.tree_storage(K, True), 3), SCRATCH),
                "rows": Spec("f64", (B, prims.tree_storage(sh.nx, False), 1), SCRATCH)}  # the rows' boundary inflows

    @staticmethod
    def specs(sh) -> dict[str, Spec]:
        """Every field __init__ allocates, by dotted name (what the budget counts)."""
        out = {**{f"cells.{k}": v for k, v in prims.Sorter.specs(*GPUFields._cells(sh)).items()},
               **GPUFields.own_specs(sh)}
        for name, count, sorted_ in (("actuators", sh.n_robots, sorts_actuators(sh.n_sources, sh.n_robots)),
                                     ("sources", sh.n_sources, sh.n_sources > engine.FAN)):
            if sorted_:
                out.update({f"{name}.{k}": v for k, v in Points.specs(sh.B, count, GPUFields._node_bits(sh)).items()})
        return out

    @staticmethod
    def bytes(sh) -> int:
        """What the fields take (the budget's "GPU driver" part)."""
        return spec_bytes(GPUFields.specs(sh), "f64")


def sorts_actuators(n_sources: int, n_robots: int) -> bool:
    """Whether the actuators' shares go through the sort by node: where a
    member has more than FAN points in all, so that a member adds at most
    FAN points (its sources) one after the other."""
    return n_robots > 0 and n_sources + n_robots > engine.FAN


class Points:
    """Points first .. first+count-1 of engine.point_source's order, as
    their 4 corner shares (engine.add_points' splat) sorted by node."""

    def __init__(self, group, B: int, first: int, count: int, node_bits: int):
        self.first, self.count = first, count
        self.so = prims.Sorter(group, B, 4 * count, node_bits)
        self.amt = group.from_specs({"amt": self.specs(B, count, node_bits)["amt"]})["amt"]

    @staticmethod
    def specs(B: int, count: int, node_bits: int) -> dict[str, Spec]:
        """The sort of the 4 count corner shares by node, and their amounts."""
        return {**{f"so.{k}": v for k, v in prims.Sorter.specs(B, 4 * count, node_bits).items()},
                "amt": Spec("f64", (B, 4 * count), SCRATCH)}


def fields_for(st) -> GPUFields:
    """The GPUFields of st, built once per State (runtime.cache)."""
    table = cache("gpu_fields", weakref.WeakKeyDictionary)
    gf = table.get(st)
    if gf is None:
        gf = table[st] = GPUFields(st)
    return gf


@ti.func
def _sensor_pairs(st: ti.template(), gf: ti.template(), b, s, n):
    """Where member b is due: sensor s's cell (exact) or cells (Gabriel)
    and its (cell, sensor) pairs, in slot order."""
    if engine.control_due(st, b, n):
        if ti.static(st.gabriel):
            cells.gabriel_members(st, b, s)
            for a in ti.static(range(st.max_overlap)):
                key = st.n_robots
                if a < st.n_member[b, s]:
                    key = st.member[b, s, a]
                gf.cells.key[b, 0, s * st.max_overlap + a] = key
                gf.cells.val[b, 0, s * st.max_overlap + a] = s
        else:
            gf.cells.key[b, 0, s] = cells.label_exact(st, b, s)  # also st.label, which a controller reads
            gf.cells.val[b, 0, s] = s


@ti.kernel
def sort_cells(st: ti.template(), gf: ti.template(), n: ti.i32, n_items: ti.i32):
    """Item 2's cells where due (every member decides): the Gabriel
    neighbours a thread per robot, the labels a thread per sensor, the
    (cell, sensor) pairs sorted by cell (sensor order within a cell, as the
    fused driver's lists), each cell's start by binary search."""
    for b, r in ti.ndrange(st.B, st.n_robots):
        if engine.control_due(st, b, n):
            cells.clear_cells(st, b, r)
            if ti.static(st.gabriel):
                cells.gabriel_robot(st, b, r)
    if ti.static(st.B * st.n_sensors <= static_loop_cap()):
        for b, s in ti.ndrange(st.B, st.n_sensors):
            _sensor_pairs(st, gf, b, s, n)
    else:
        for e in range(n_items):  # past the dispatch limit: a bound at run time
            b = e // st.n_sensors
            _sensor_pairs(st, gf, b, e - b * st.n_sensors, n)
    if ti.static(st.gabriel):  # the sensors in more than one cell, a tree sum
        for b, c in ti.ndrange(st.B, ti.static(engine.fan_blocks(st.n_sensors))):
            acc = ti.f64(0.0)
            for s in range(c * engine.FAN, ti.min((c + 1) * engine.FAN, st.n_sensors)):
                acc += 1.0 if st.n_member[b, s] > 1 else 0.0
            gf.over[b, c, 0] = acc
        prims.fold(gf.over, st.n_sensors, False, 2)
        for b in range(st.B):
            if engine.control_due(st, b, n):
                st.overlap[b] = (gf.over[b, ti.static(prims.tree_storage(st.n_sensors, False) - 1), 0]
                                 / ti.max(st.n_sensors, 1))
    # members not due sort their last pairs again: a stable sort of pairs
    # already sorted (or of any pass's output) gives the same order
    prims.radix_sort(gf.cells)
    for b, r in ti.ndrange(st.B, st.n_robots + 1):
        st.cell_start[b, r] = prims.lower_bound(gf.cells, b, r)


@ti.func
def _cell_piece(st: ti.template(), gf: ti.template(), b, r, piece):
    lo = st.cell_start[b, r]
    hi = st.cell_start[b, r + 1]
    for k in ti.static(range(4)):
        gf.parts[b, r, piece, k] = prims.range_piece(gf.tree, gf.cells.n, b, lo, hi, piece, k)


@ti.kernel
def cell_sums(st: ti.template(), gf: ti.template(), n: ti.i32, n_pieces: ti.i32):
    """Every step each cell's reading sum; where due its moments and
    centroid: per sorted pair its values (a thread per FAN pairs), their
    tree sums, each cell's range sum in pieces (a thread per piece), the
    pieces added in order (a thread per robot)."""
    R = ti.static(st.n_robots)
    for b, c in ti.ndrange(st.B, gf.cells.blocks):
        due = engine.control_due(st, b, n)
        for e in range(c * engine.FAN, ti.min((c + 1) * engine.FAN, gf.cells.n)):
            v = ti.f64(0.0)
            phi = ti.f64(0.0)
            q = vec2(0.0, 0.0)
            if gf.cells.key[b, gf.cells.out, e] < R:
                s = gf.cells.val[b, gf.cells.out, e]
                v = ti.cast(st.reading[b, s], ti.f64)
                phi = cells.density(v)
                q = cells.sensor_q(st, s)
            gf.tree[b, e, 3] = v
            if due:
                m, mx, my = cells.moments(phi, q)
                gf.tree[b, e, 0] = m
                gf.tree[b, e, 1] = mx
                gf.tree[b, e, 2] = my
    prims.fold(gf.tree, gf.cells.n, True, 1)
    P = ti.static(gf.parts.shape[2])
    if ti.static(st.B * R * P <= static_loop_cap()):
        for b, r, piece in ti.ndrange(st.B, R, P):
            _cell_piece(st, gf, b, r, piece)
    else:
        for e in range(n_pieces):  # past the dispatch limit: a bound at run time
            b = e // (R * P)
            f = e - b * (R * P)
            _cell_piece(st, gf, b, f // P, f - (f // P) * P)
    for b, r in ti.ndrange(st.B, R):
        st.cell_sum[b, r] = prims.range_total(gf.parts, b, r, 3)
        if engine.control_due(st, b, n):
            for k in ti.static(range(3)):
                st.cell_acc[b, r, k] = prims.range_total(gf.parts, b, r, k)
            st.cell_count[b, r] = st.cell_start[b, r + 1] - st.cell_start[b, r]
            cells.finish_centroid(st, b, r)


@ti.kernel
def empty_cells(st: ti.template(), n: ti.i32):
    """Item 2 without sensors: every cell empty, each centroid its robot."""
    for b, r in ti.ndrange(st.B, st.n_robots):
        st.cell_sum[b, r] = 0.0
        if engine.control_due(st, b, n):
            cells.clear_cells(st, b, r)
            if ti.static(st.gabriel):
                cells.gabriel_robot(st, b, r)  # neighbours and radii, as the other drivers find them
            cells.finish_centroid(st, b, r)


@ti.func
def sort_points(st: ti.template(), pts: ti.template(), t):
    """The corner shares of pts' points at time t (diffusion.splat's, a
    thread per point), sorted by node; a share that is not added (no rate,
    no weight, a Dirichlet node) is keyed past every node."""
    nxy = ti.static(st.nx * st.ny)
    for b, k in ti.ndrange(st.B, pts.count):
        a, x, y = engine.point_source(st, b, pts.first + k, t)
        i0, j0, tx, ty = diffusion.splat_cell(st.par[b].hx, st.par[b].hy, x, y, st.nx, st.ny)
        amount = a * st.par[b].dt_s
        for c in ti.static(range(4)):
            ii, jj, wgt, area, ok = diffusion.splat_share(st.par, st.bc, b, i0, j0, tx, ty, c, st.nx, st.ny)
            key = nxy
            if a != 0.0 and ok:
                key = ii * st.ny + jj
            pts.so.key[b, 0, 4 * k + c] = key
            pts.so.val[b, 0, 4 * k + c] = 4 * k + c
            pts.amt[b, 4 * k + c] = amount * wgt / area
    prims.radix_sort(pts.so)


@ti.func
def gather_points(st: ti.template(), pts: ti.template(), q):
    """Add the sorted shares to rho[:, q]: the first share of each node (a
    thread per FAN shares) adds its node's run in point order, the order in
    which engine.add_points adds them one after the other."""
    nxy = ti.static(st.nx * st.ny)
    for b, c in ti.ndrange(st.B, pts.so.blocks):
        for e in range(c * engine.FAN, ti.min((c + 1) * engine.FAN, pts.so.n)):
            key = pts.so.key[b, pts.so.out, e]
            prev = -1
            if e > 0:
                prev = pts.so.key[b, pts.so.out, e - 1]
            if key < nxy and key != prev:
                i = key // st.ny
                j = key - i * st.ny
                v = st.rho[b, q, i, j]
                f = e
                while f < pts.so.n:
                    if pts.so.key[b, pts.so.out, f] != key:
                        break
                    v += ti.cast(pts.amt[b, pts.so.val[b, pts.so.out, f]], st.rho.dtype)
                    f += 1
                st.rho[b, q, i, j] = v


@ti.kernel
def sort_actuators(st: ti.template(), gf: ti.template()):
    """The actuators' shares for this step's substeps (their rates and
    places hold over the step)."""
    sort_points(st, gf.actuators, 0.0)


GRID_STRIDE_THREADS = 65_536  # Taichi's SPIR-V runs a loop with a run-time bound on at most this many threads


def serial_iterations(sh) -> int:
    """An upper bound on the loop iterations one thread of this driver runs
    in a launch, loop entries included (lavapipe counts both; measured: two
    loops of 40,000 stopped at 40,000 + 25,534), from the loops as written
    here, in prims.py, engine.py and cells.py. Worst cases are assumed:
    every point's share on one node, every sensor in max_overlap cells."""
    S, R = sh.n_sensors, sh.n_robots
    gab = sh.gabriel
    mo = sh.max_overlap if gab else 1
    nodes = sh.B * sh.nx * sh.ny
    per_robot = (R * R + R + R * (sh.max_neighbours + 5)) if gab else 0  # neighbours, clipping
    per_sensor = R * ((sh.max_neighbours + 2) if gab else 1) + mo  # nearest robot, membership; its pairs
    if sh.B * S > static_loop_cap():
        per_sensor *= -(-(sh.B * S) // GRID_STRIDE_THREADS)  # the label loop, grid-stride
    n_pieces = sh.B * max(R, 1) * prims.range_parts(S * mo)
    if n_pieces > static_loop_cap():  # the range-sum pieces, grid-stride
        per_sensor = max(per_sensor, -(-n_pieces // GRID_STRIDE_THREADS) * 4 * (engine.FAN + 8))
    node_loop = -(-nodes // GRID_STRIDE_THREADS)  # substep's nodes, grid-stride
    chunk_loop = (engine.FAN + 1) * -(-(nodes // engine.FAN + 1) // GRID_STRIDE_THREADS)  # record's first level
    serial_points = 5 * min(sh.n_sources + R, engine.FAN)  # a member's points one by one (at most FAN)
    gather = 4 * max(R, sh.n_sources) + engine.FAN  # a node's run of shares
    search = (S * mo).bit_length() + 2  # a cell's start
    return max(per_robot, per_sensor, node_loop, chunk_loop, serial_points, gather, search,
               engine.n_columns(R),  # a row of the series (copy_rows, upload)
               5 * sh.substeps + 4,  # a point's ledger terms over the substeps
               engine.FAN + 2,  # a block of a sort pass
               4 * (engine.FAN + 2 + len(engine.fan_levels(S * mo))),  # a range sum's piece, 4 columns
               4 * (engine.FAN + 1),  # a level of a tree sum, up to 4 columns (the cells')
               sh.ny)  # a row of fill_initial and copy_member_field


@ti.kernel
def read_sensors(st: ti.template(), n: ti.i32, p: ti.i32, n_items: ti.i32):
    """Item 1: every reading, one thread a sensor; then the sum of readings
    and the safe and overdosed counts as tree sums of fan-in FAN (level k's partial c adds
    level k-1's entries c*FAN ..), the total at the last offset."""
    if ti.static(st.B * st.n_sensors <= static_loop_cap()):
        for b, s in ti.ndrange(st.B, st.n_sensors):
            cells.read_sensor(st, b, s, n, p, st.par[b].noise_std)
    else:
        for e in range(n_items):  # past the dispatch limit: a bound at run time
            b = e // st.n_sensors
            cells.read_sensor(st, b, e - b * st.n_sensors, n, p, st.par[b].noise_std)
    for b, c in ti.ndrange(st.B, ti.static(engine.fan_blocks(st.n_sensors))):
        lo = st.par[b].safe_min
        hi = st.par[b].safe_max
        acc = ti.f64(0.0)
        n_safe = ti.f64(0.0)
        n_below = ti.f64(0.0)
        for s in range(c * engine.FAN, ti.min((c + 1) * engine.FAN, st.n_sensors)):
            v = ti.cast(st.reading[b, s], ti.f64)
            acc += v
            n_safe += cells.is_safe(v, lo, hi)
            n_below += cells.is_below(v, lo)
        st.sensor_fan[b, c, 0] = acc
        st.sensor_fan[b, c, 1] = n_safe
        st.sensor_fan[b, c, 2] = n_below
    prims.fold(st.sensor_fan, st.n_sensors, False, 2)


@ti.func
def _mass_chunk(st: ti.template(), b, c, p):
    """sum w_ij rho_ij over nodes c*FAN .. (c+1)*FAN-1 of member b (i-major)."""
    acc = ti.f64(0.0)
    for f in range(c * engine.FAN, ti.min((c + 1) * engine.FAN, st.nx * st.ny)):
        i = f // st.ny
        j = f - i * st.ny
        acc += diffusion.trapezoid_weight(i, j, st.nx, st.ny) * ti.cast(st.rho[b, p, i, j], ti.f64)
    return acc


@ti.kernel
def record(st: ti.template(), gf: ti.template(), n: ti.i32, p: ti.i32, row: ti.i32, n_chunks: ti.i32):
    """Items 3-4: the release rates, one thread a robot; the trapezoid mass
    as a tree sum (level 1: a thread per FAN nodes, n_chunks of them in all,
    the run-time bound used past the dispatch limit); the row of step n;
    the ledger's terms of step n, a thread a point, as a tree sum."""
    nodes = ti.static(engine.fan_levels(st.nx * st.ny))
    sens = ti.static(engine.fan_levels(st.n_sensors))
    per = ti.static(nodes[1])
    if ti.static(st.B * per <= static_loop_cap()):
        for b, c in ti.ndrange(st.B, per):
            st.mass_fan[b, c, 0] = _mass_chunk(st, b, c, p)
    else:
        for e in range(n_chunks):  # past the dispatch limit: a bound at run time
            b = e // per
            st.mass_fan[b, e - b * per, 0] = _mass_chunk(st, b, e - b * per, p)
    prims.fold(st.mass_fan, st.nx * st.ny, False, 2)
    for b, r in ti.ndrange(st.B, st.n_robots):
        on = engine.releasing(st, b, n)
        if st.ipar[b].own_release == 0:  # else a controller wrote them (controllers.Hook)
            cells.release_rate(st, b, r, on)
    for b in range(st.B):
        last_s = ti.static(max(0, sum(sens[1:]) - 1))  # the tree's root (index 0 for one sensor or none)
        s_sum = st.sensor_fan[b, last_s, 0]
        n_safe = st.sensor_fan[b, last_s, 1]
        n_below = st.sensor_fan[b, last_s, 2]
        mass = st.mass_fan[b, ti.static(max(0, sum(nodes[1:]) - 1)), 0]
        engine.write_base(st, b, row, n, mass * st.par[b].hx * st.par[b].hy, s_sum, n_safe, n_below)
    for b, r in ti.ndrange(st.B, st.n_robots):
        engine.record_robot(st, b, r, row, n)
    for b, i in ti.ndrange(st.B, st.nx):
        st.flux_row[b, i] = 0.0  # the substeps of step n add theirs (close_step)
    K = ti.static(st.n_sources + st.n_robots)
    for b, k in ti.ndrange(st.B, K):
        src, rel, drop = engine.ledger_point(st, b, k, n)
        gf.points[b, k, 0] = src
        gf.points[b, k, 1] = rel
        gf.points[b, k, 2] = drop
    prims.fold(gf.points, max(K, 1), True, 1)
    for b in range(st.B):
        root = ti.static(prims.tree_storage(max(K, 1), True) - 1)
        st.ledger_step[b, engine.L_STEP_SOURCE_IN] = gf.points[b, root, 0]
        st.ledger_step[b, engine.L_STEP_RELEASED] = gf.points[b, root, 1]
        st.ledger_step[b, engine.L_STEP_DROPPED] = gf.points[b, root, 2]


@ti.kernel
def close_step(st: ti.template(), gf: ti.template()):
    """Item 5: the step's boundary inflow as a tree sum over the rows, and
    its terms into the ledger's books."""
    for b, c in ti.ndrange(st.B, ti.static(engine.fan_blocks(st.nx))):
        acc = ti.f64(0.0)
        for i in range(c * engine.FAN, ti.min((c + 1) * engine.FAN, st.nx)):
            acc += st.flux_row[b, i]
        gf.rows[b, c, 0] = acc
    prims.fold(gf.rows, st.nx, False, 2)
    for b in range(st.B):
        engine.close_step(st, b, gf.rows[b, ti.static(prims.tree_storage(st.nx, False) - 1), 0])
    for b, r in ti.ndrange(st.B, st.n_robots):
        engine.close_robot(st, b, r)


@ti.kernel
def substep(st: ti.template(), gf: ti.template(), p: ti.i32, t: ti.f64, n_nodes: ti.i32):
    """One field substep rho[:, p] -> rho[:, 1-p], one thread a node (n_nodes
    = B nx ny, the run-time bound used past the dispatch limit); then the
    point sources at time t and the actuators, in engine.add_points' order:
    each member's points one after the other where they are at most FAN,
    else their shares sorted by node (sort_points; the actuators' sorted
    once a step, by sort_actuators) and added a node a thread."""
    nxy = ti.static(st.nx * st.ny)
    if ti.static(st.B * nxy <= static_loop_cap()):
        for b, i, j in ti.ndrange(st.B, st.nx, st.ny):
            diffusion.diffuse_node(st.rho, st.par, st.bc, b, p, i, j)
    else:
        for e in range(n_nodes):  # past the dispatch limit: a bound at run time
            b = e // nxy
            f = e - b * nxy
            i = f // st.ny
            diffusion.diffuse_node(st.rho, st.par, st.bc, b, p, i, f - i * st.ny)
    for b, i in ti.ndrange(st.B, st.nx):  # the ledger's boundary inflow (at most ny nodes a row)
        st.flux_row[b, i] = st.flux_row[b, i] + diffusion.row_inflow(st.rho, False, b, p, 0, st.par, st.bc, i,
                                                                     st.nx)
    if ti.static(not gf.sorted_sources and not gf.sorted_actuators):
        for b in range(st.B):
            engine.add_points(st, b, 1 - p, t, 0, st.n_sources + st.n_robots)
    else:
        if ti.static(not gf.sorted_sources):
            for b in range(st.B):
                engine.add_points(st, b, 1 - p, t, 0, st.n_sources)
        else:
            sort_points(st, gf.sources, t)
            gather_points(st, gf.sources, 1 - p)
        if ti.static(not gf.sorted_actuators):
            for b in range(st.B):
                engine.add_points(st, b, 1 - p, t, st.n_sources, st.n_sources + st.n_robots)
        else:
            gather_points(st, gf.actuators, 1 - p)


class GPUDriver(ParallelDriver):
    """The parallel driver's order of a step, with the cell update and the
    field's substeps of the kernels above and in engine.py."""

    name = "gpu"
    runs_on_gpu = True
    checkpoint_parts = ("GPU driver's sorts",)

    @classmethod
    def scratch_specs(cls, sh) -> dict[str, Spec]:
        """The tree sums (fan-in engine.FAN) of the readings, safe and
        overdosed counts, and of the mass; the parallel driver's row inflows."""
        return {"sensor_fan": Spec("f64", (sh.B, engine.fan_storage(sh.n_sensors), 3), SCRATCH),
                "mass_fan": Spec("f64", (sh.B, engine.fan_storage(sh.nx * sh.ny), 1), SCRATCH),
                **row_inflow_specs(sh)}

    @classmethod
    def budget_parts(cls, sc, sh) -> dict[str, int]:
        return {"GPU driver's sorts": GPUFields.bytes(sh)}

    def checkpoint_fields(self) -> dict:
        """The sorts and tree sums (GPUFields) and the points' sorts where it has them."""
        gf = fields_for(self.sim.st)
        out = {**plain_fields(gf, "gf."), **plain_fields(gf.cells, "gf.cells.")}
        for name in ("actuators", "sources"):
            pts = getattr(gf, name)
            if pts is not None:
                out.update(plain_fields(pts, f"gf.{name}."))
                out.update(plain_fields(pts.so, f"gf.{name}.so."))
        return out

    @staticmethod
    def parallel_extents(sh) -> dict:
        """The top-level loops of a step's kernels (:func:`parallel_extents`), for the bench."""
        return parallel_extents(sh)

    def __init__(self, sim):
        super().__init__(sim)
        rt = runtime.current()
        need = serial_iterations(sim.shape)
        if rt.arch == "vulkan" and vulkan.is_lavapipe(rt.device) and need > vulkan.LAVAPIPE_MAX_ITERATIONS:
            raise SimulationError(
                f"{sim.scenarios[0].source_file or sim.scenarios[0].name}: on Mesa's CPU Vulkan driver (lavapipe) "
                f"a thread stops after {vulkan.LAVAPIPE_MAX_ITERATIONS:,} loop iterations, and this run's "
                f"loops need {need:,} (from its robots, sensors and rows; with Gabriel cells mostly robots x "
                "robots); use --arch cpu or a GPU, or fewer robots (robots.count) or sensors (sensors.nx, "
                "sensors.ny, sensors.stride)")

    def warm_up(self, parity: int) -> None:
        self.gf = fields_for(self.sim.st)
        self.schedule = engine.control_schedule(self.sim.st)
        super().warm_up(parity)

    def read(self, st, at: At) -> None:
        read_sensors(st, at.n, at.p, st.B * st.n_sensors)

    def update_cells(self, st, at: At) -> None:
        """Items 2-3 where due, and every step each cell's reading sum (at step -1
        no update is due: it compiles the sort and sums the cells)."""
        if st.n_robots == 0:
            return
        if st.n_sensors == 0:
            empty_cells(st, at.n)
            return
        if at.n < 0 or engine.due_any(self.schedule, at.n):
            sort_cells(st, self.gf, at.n, st.B * st.n_sensors)
        cell_sums(st, self.gf, at.n, st.B * st.n_robots * self.gf.parts.shape[2])

    def record(self, st, at: At) -> None:
        record(st, self.gf, at.n, at.p, at.row, st.B * engine.fan_levels(st.nx * st.ny)[1])

    def close_step(self, st, at: At) -> None:
        close_step(st, self.gf)

    def advance_field(self, st, at: At) -> None:
        """Item 5: the actuators' shares sorted (where they are many), then
        one launch per substep."""
        if self.gf.actuators is not None:
            sort_actuators(st, self.gf)
        for sub in range(at.substeps):
            substep(st, self.gf, (at.p + sub) % 2, at.t + sub * at.dt_s, st.B * st.nx * st.ny)


def parallel_extents(sh) -> dict[str, list[tuple[str, int, int]]]:
    """Per kernel of a control step of this driver, its top-level loops as
    written above and in prims.py: (what a thread does, how many threads,
    how many items the loop reads). A GPU wants at least items / 64
    threads in every loop. For the bench's parallel-iterations row."""
    B, S, R = sh.B, sh.n_sensors, sh.n_robots
    nodes = B * sh.nx * sh.ny
    pairs = max(S * (sh.max_overlap if sh.gabriel else 1), 1)

    def tree(name, n):
        sizes = fan_levels(n)
        return [(f"{name}: a partial sum, level {k}", B * sizes[k], B * sizes[k - 1]) for k in range(1, len(sizes))]

    def sort(name, n, key_bits):
        passes, digit = prims.radix_plan(key_bits)
        blocks = -(-n // FAN)
        scan = tree(f"{name} sort: the digit counts' scan", (1 << digit) * blocks)
        one = [(f"{name} sort: a block's digits", B * blocks, B * n)] + scan + \
              [(f"{name} sort: a block's keys to their places", B * blocks, B * n)]
        return one * passes

    def points(name, count, sorted_, per_step):
        if not sorted_:
            return [(f"a member: its {name}, one by one", B, B * count)] if count else []
        gather = [(f"{name}: a block of node runs", B * -(-4 * count // FAN), B * 4 * count)]
        return gather if per_step else sort(name, 4 * count, (sh.nx * sh.ny).bit_length()) + gather

    out = {"read_sensors": [("a sensor: its reading", B * S, B * S)] + tree("readings", S)}
    if R and S:
        out["sort_cells (when due)"] = [("a robot: clear, Gabriel neighbours", B * R, B * R),
                                        ("a sensor: its cell, its pairs", B * S, B * S)] \
            + (tree("sensors in 2+ cells", S) if sh.gabriel else []) + sort("cell", pairs, R.bit_length()) \
            + [("a robot: its cell's start, by bisection", B * (R + 1), B * (R + 1) * pairs.bit_length())]
        out["cell_sums"] = [("a block of pairs: their values", B * -(-pairs // FAN), B * pairs)] \
            + tree("cells' values", pairs) \
            + [("a piece of a cell's range", B * R * prims.range_parts(pairs), B * R * prims.range_parts(pairs) * FAN),
               ("a robot: its pieces in order", B * R, B * R * prims.range_parts(pairs))]
    K = max(sh.n_sources + R, 1)
    out["record"] = tree("mass", sh.nx * sh.ny) + [("a robot: release rate, its columns", B * R, B * R),
                                                    ("a member: its columns", B, B),
                                                    ("a point: its ledger terms over the substeps", B * K,
                                                     B * K * sh.substeps)] \
        + tree("ledger terms", K)
    out["close_step"] = [("a block of rows: their boundary inflow", B * -(-sh.nx // FAN), B * sh.nx)] \
        + tree("rows' inflow", sh.nx)[1:] + [("a robot: its release into the books", B * R, B * R)]
    acts, srcs = sorts_actuators(sh.n_sources, R), sh.n_sources > FAN
    if acts:
        out["sort_actuators"] = sort("actuator", 4 * R, (sh.nx * sh.ny).bit_length())
    out["substep"] = [("a node: the stencil", nodes, nodes),
                      ("a row: its boundary inflow (the ledger)", B * sh.nx, B * 4 * (sh.nx + sh.ny))] + (
        points("point sources", sh.n_sources, srcs, False) + points("actuators", R, acts, True) if acts or srcs
        else points("point sources and actuators", sh.n_sources + R, False, False))
    out["robots_parallel"] = [("a robot: forces, motion", B * R, B * R), ("a member: the unavoidable count", B, B)]
    return out
