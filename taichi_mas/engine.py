"""The time step as kernels: the pieces of docs/model.md §11, per member.

The per-item functions of a step (readings, rows, the point list, the robot
step) and the kernels the parallel and GPU drivers launch one after another:
``read_parallel``, ``record_parallel``, ``substep_parallel``,
``robots_parallel``, each parallel over (member, row), (member, sensor) or
(member, robot); plus set-up (``upload``, ``fill_initial``, ``init_cells``)
and read-back. The order of a step is decided in taichi_mas/drivers/ only
(the fused driver's whole-step kernel is there too).

The parallel kernels (``*_parallel``) read the parallel and GPU drivers'
scratch (their ``scratch_specs``: block sums, row sums, row inflows), so
they run on a State built for one of those drivers.

The drivers agree to round-off, not bit for bit (tests/test_field.py: 1e-15
on the field): their sums run in different orders (serial per member in the
fused driver; per sensor block, tile and band in the parallel one; per block
and per tree of the sorted cell lists in the GPU one). Each driver alone
repeats its numbers run to run: none adds floats with atomics (but for the
parallel driver's guard in binning/tiles.py, which no sensor reaches).
"""


import numpy as np
import taichi as ti

from . import cells, diffusion, fields, fmath, motion
from . import params as I
from .motion import vec2

# Taichi's CPU backend runs a range-for of a few hundred heavy iterations on
# one thread (measured: 256 used one core, 1,024 both), so a loop over few
# heavy items gives each item SPREAD iterations, of which only the first works
# (drivers/fused.py, stencil.py, binning/tiles.py)
SPREAD = 1024


# series columns; the ledger's (docs/model.md §13) are cumulative through the step before the row's
C_T, C_MASS, C_SUM, C_SAFE, C_OVERLAP, C_UNAVOIDABLE, C_SOURCE_IN, C_RELEASED, C_BOUNDARY_OUT, C_OVERDOSE = range(10)
N_BASE = 10
R_X, R_Y, R_VX, R_VY, R_CX, R_CY, R_U, R_DOBS, R_RELEASED = range(9)
N_PER_ROBOT = 9
# st.ledger's columns, the books through the last step; st.ledger_step's, the step under way's terms
L_SOURCE_IN, L_RELEASED, L_BOUNDARY_OUT = range(3)
L_STEP_SOURCE_IN, L_STEP_RELEASED, L_STEP_DROPPED = range(3)
NAN = float("nan")


INITIAL_ZERO, INITIAL_GAUSSIAN, INITIAL_ARRAY = range(3)  # fill_initial's kinds (config initial.type)


FAN = 64  # the fan-in of the GPU driver's tree sums: every loop of them has a thread per 64 items


def fan_levels(n: int) -> tuple[int, ...]:
    """Sizes of a tree sum of n items by FAN: n, ceil(n / FAN), ..., 1."""
    sizes = [max(n, 1)]
    while sizes[-1] > 1:
        sizes.append(-(-sizes[-1] // FAN))
    return tuple(sizes)


def fan_blocks(n: int) -> int:
    """Level 1 of a tree sum of n items: its blocks of FAN (1 for n <= FAN, none or one item too)."""
    return max(1, -(-n // FAN))


def fan_storage(n: int) -> int:
    """The partial sums a tree sum of n items keeps (every level after the items)."""
    return max(1, sum(fan_levels(n)[1:]))


def n_columns(n_robots: int) -> int:
    return N_BASE + N_PER_ROBOT * n_robots


# --- pieces of a step, per member ---------------------------------------------

@ti.func
def rcol(r, k):
    return N_BASE + N_PER_ROBOT * r + k


@ti.func
def is_active(st: ti.template(), b, n):
    return n >= st.ipar[b].react_step


@ti.func
def releasing(st: ti.template(), b, n):
    """Whether member b's robots release at step n (docs/model.md §7): from
    the reaction step on, and not in the uncontrolled mode."""
    return is_active(st, b, n) and st.ipar[b].mode != I.Mode.UNCONTROLLED


@ti.func
def control_due(st: ti.template(), b, n):
    return is_active(st, b, n) and n % st.ipar[b].period_steps == 0


def control_schedule(st) -> tuple:
    """(react_step, period_steps) of every member, read back once, for :func:`due_any`."""
    return st.ipar.react_step.to_numpy(), st.ipar.period_steps.to_numpy()


def due_any(schedule: tuple, n: int) -> bool:
    """control_due for some member at step n (the kernels then decide per member)."""
    react, period = schedule
    return bool(np.any((n >= react) & (n % np.maximum(period, 1) == 0)))


@ti.func
def nearest_obstacle_distance(st: ti.template(), b, r, t):
    """Distance from robot r to the nearest obstacle's disk, NaN where the
    member has no obstacle."""
    d = ti.f64(NAN)
    if ti.static(st.n_obstacles > 0):
        p = cells.robot_p(st, b, r)
        for o in range(st.n_obstacles):
            if st.ob_flag[b, o].used:
                po, _ = motion.path_state(st.ob_wp, st.ob_nwp, st.ob[b, o].speed, b, o, t)
                do = (po - p).norm() - st.ob[b, o].radius
                if not (d <= do):  # also takes the first: NaN <= x is false
                    d = do
    return d


@ti.func
def record_robot(st: ti.template(), b, r, row, n):
    """Robot r's columns of the row of step n."""
    t = n * st.par[b].dt
    st.series[b, row, rcol(r, R_X)] = st.pos[b, r, 0]
    st.series[b, row, rcol(r, R_Y)] = st.pos[b, r, 1]
    st.series[b, row, rcol(r, R_VX)] = st.vel[b, r, 0]
    st.series[b, row, rcol(r, R_VY)] = st.vel[b, r, 1]
    st.series[b, row, rcol(r, R_CX)] = st.centroid[b, r, 0]
    st.series[b, row, rcol(r, R_CY)] = st.centroid[b, r, 1]
    st.series[b, row, rcol(r, R_U)] = st.release[b, r]
    st.series[b, row, rcol(r, R_DOBS)] = nearest_obstacle_distance(st, b, r, t)
    st.series[b, row, rcol(r, R_RELEASED)] = st.released[b, r]


@ti.func
def write_base(st: ti.template(), b, row, n, mass, s_sum, n_safe, n_below):
    """The member's own columns of the row of step n (the unavoidable count is set by the step)."""
    st.series[b, row, C_T] = n * st.par[b].dt
    st.series[b, row, C_MASS] = mass
    st.series[b, row, C_SUM] = s_sum
    st.series[b, row, C_SAFE] = n_safe / ti.max(st.n_sensors, 1)
    st.series[b, row, C_OVERLAP] = st.overlap[b]
    st.series[b, row, C_UNAVOIDABLE] = 0.0
    st.series[b, row, C_SOURCE_IN] = st.ledger[b, L_SOURCE_IN]
    st.series[b, row, C_RELEASED] = st.ledger[b, L_RELEASED]
    st.series[b, row, C_BOUNDARY_OUT] = st.ledger[b, L_BOUNDARY_OUT]
    st.series[b, row, C_OVERDOSE] = n_below / ti.max(st.n_sensors, 1)


@ti.func
def write_row(st: ti.template(), b, row, n, mass, s_sum, n_safe, n_below):
    """Item 4 of docs/model.md §11: the row of step n, robot by robot in one thread."""
    write_base(st, b, row, n, mass, s_sum, n_safe, n_below)
    for r in range(st.n_robots):
        record_robot(st, b, r, row, n)


@ti.func
def field_mass(st: ti.template(), b, p):
    """The trapezoid mass of rho[b, p], row by row in one thread (the fused driver)."""
    m = ti.f64(0.0)
    for i in range(st.nx):
        m += diffusion.row_mass(st.rho, b, p, i, i == 0 or i == st.nx - 1)
    return m * st.par[b].hx * st.par[b].hy


@ti.func
def point_source(st: ti.template(), b, k, t):
    """(rate, x, y) of point k at time t (docs/model.md §4): k < n_sources a
    disturbance, A(t) at its place on its path; then the actuators, minus the
    release rate at each robot. Both field paths add the points in this order."""
    a = ti.f64(0.0)
    x = ti.f64(0.0)
    y = ti.f64(0.0)
    if k < st.n_sources:
        a = diffusion.source_rate(st.src, st.src_flag, b, k, t)
        if a != 0.0:
            pos, _ = motion.path_state(st.src_wp, st.src_nwp, st.src[b, k].speed, b, k, t)
            x = pos[0]
            y = pos[1]
    else:
        r = k - st.n_sources
        a = -st.release[b, r]
        x = st.pos[b, r, 0]
        y = st.pos[b, r, 1]
    return a, x, y


@ti.func
def add_sources(st: ti.template(), b, q, t):
    """Disturbances at time t (start of the substep) and the actuators."""
    add_points(st, b, q, t, 0, st.n_sources + st.n_robots)


@ti.func
def add_points(st: ti.template(), b, q, t, lo, hi):
    """Points lo .. hi-1 of point_source's order, one after the other."""
    dt_s = st.par[b].dt_s
    # one loop over sources then actuators, so the splat is compiled once
    for k in range(lo, hi):
        a, x, y = point_source(st, b, k, t)
        if a != 0.0:
            diffusion.splat(st.rho, st.par, st.bc, b, q, x, y, a * dt_s)


# --- the ledger (docs/model.md §13) --------------------------------------------------

@ti.func
def point_ledger(st: ti.template(), b, k, n):
    """What point k adds over the substeps of step n: its amounts A dt_s
    (negative for an actuator), and the part of them whose bilinear shares
    fall on Dirichlet nodes, which drop them (diffusion.splat_share)."""
    dt_s = st.par[b].dt_s
    t0 = n * st.par[b].dt
    added = ti.f64(0.0)
    dropped = ti.f64(0.0)
    for sub in range(st.substeps):
        a, x, y = point_source(st, b, k, t0 + sub * dt_s)
        if a != 0.0:
            amount = a * dt_s
            added += amount
            i0, j0, tx, ty = diffusion.splat_cell(st.par[b].hx, st.par[b].hy, x, y, st.nx, st.ny)
            for c in range(4):
                ii, jj, wgt, area, ok = diffusion.splat_share(st.par, st.bc, b, i0, j0, tx, ty, c, st.nx, st.ny)
                if wgt != 0.0 and not ok:
                    dropped += amount * wgt
    return added, dropped


@ti.func
def ledger_point(st: ti.template(), b, k, n):
    """Point k's terms of step n: (source in, released, dropped); an
    actuator's release also into released_step[b, r]."""
    added, dropped = point_ledger(st, b, k, n)
    src = ti.f64(0.0)
    rel = ti.f64(0.0)
    if k < st.n_sources:
        src = added
    else:
        rel = -added
        st.released_step[b, k - st.n_sources] = rel
    return src, rel, dropped


@ti.func
def ledger_step(st: ti.template(), b, n):
    """The terms of step n, point by point in one thread (record, items 3-4)."""
    src = ti.f64(0.0)
    rel = ti.f64(0.0)
    drop = ti.f64(0.0)
    for k in range(st.n_sources + st.n_robots):
        s, r, d = ledger_point(st, b, k, n)
        src += s
        rel += r
        drop += d
    st.ledger_step[b, L_STEP_SOURCE_IN] = src
    st.ledger_step[b, L_STEP_RELEASED] = rel
    st.ledger_step[b, L_STEP_DROPPED] = drop


@ti.func
def close_step(st: ti.template(), b, inflow):
    """After the substeps of a step: its terms into the books; inflow, the
    mass its substeps brought in through the boundary (diffusion.row_inflow)."""
    # a member's own entries (no atomic: on Vulkan an f64 one does not validate)
    st.ledger[b, L_SOURCE_IN] = st.ledger[b, L_SOURCE_IN] + st.ledger_step[b, L_STEP_SOURCE_IN]
    st.ledger[b, L_RELEASED] = st.ledger[b, L_RELEASED] + st.ledger_step[b, L_STEP_RELEASED]
    st.ledger[b, L_BOUNDARY_OUT] = st.ledger[b, L_BOUNDARY_OUT] + (st.ledger_step[b, L_STEP_DROPPED] - inflow)


@ti.func
def close_robot(st: ti.template(), b, r):
    st.released[b, r] = st.released[b, r] + st.released_step[b, r]


@ti.kernel
def close_step_parallel(st: ti.template(), row: ti.i32):
    """close_step for every member, the rows' inflows added in row order;
    the mass column of the row, from the rows' shares its first substep summed."""
    for b in range(st.B):
        inflow = ti.f64(0.0)
        for i in range(st.nx):
            inflow += st.flux_row[b, i]
        close_step(st, b, inflow)
        mass_column(st, b, row)
    for b, r in ti.ndrange(st.B, st.n_robots):
        close_robot(st, b, r)


@ti.func
def robot_step(st: ti.template(), b, r, n):
    """docs/model.md §11 item 6 for robot r; returns 1 if a collision was unavoidable."""
    unavoidable = 0
    if is_active(st, b, n) and st.ipar[b].mode == I.Mode.CVT:
        dt = st.par[b].dt
        t = n * dt
        a_max = st.par[b].a_max
        p = cells.robot_p(st, b, r)
        v = vec2(st.vel[b, r, 0], st.vel[b, r, 1])
        c = vec2(st.centroid[b, r, 0], st.centroid[b, r, 1])
        f = motion.pd_force(p, v, c, st.par[b].k_p, st.par[b].k_v)
        for o in range(st.n_obstacles):
            if st.ob_flag[b, o].used:
                po, vo = motion.path_state(st.ob_wp, st.ob_nwp, st.ob[b, o].speed, b, o, t)
                fr, un = motion.repulsive_force(p, v, po, vo, st.ob[b, o].radius,
                                                st.par[b].rho_0, st.par[b].eta, a_max)
                f += fr
                unavoidable |= un
        f = motion.saturate(f, a_max)
        p, v = motion.integrate(p, v, f, dt, st.par[b].lx, st.par[b].ly)
        st.pos[b, r, 0] = p[0]
        st.pos[b, r, 1] = p[1]
        st.vel[b, r, 0] = v[0]
        st.vel[b, r, 1] = v[1]
    return unavoidable


# --- the parallel driver ----------------------------------------------------------

READ_TILE = 32  # nodes a side of the tiles of read_order


def read_order(ij: np.ndarray) -> np.ndarray:
    """The order in which read_parallel takes the readings: by tiles of
    READ_TILE x READ_TILE nodes (rows of tiles, then along j), inside a tile
    by node (i, then j), ties in sensor order. A tile's nodes lie on few
    rows of the field, and its sensors' entries (their nodes, their
    readings) on few lines of memory, whichever way the sensors are
    numbered: by rows only, the readings of a layout numbered along x first
    were written 1,024 entries apart, one cache line each."""
    i, j = ij[:, 0], ij[:, 1]
    return np.lexsort((np.arange(len(ij)), j, i, j // READ_TILE, i // READ_TILE)).astype(np.int32)


@ti.kernel
def read_parallel(st: ti.template(), n: ti.i32, p: ti.i32):
    """Item 1: every reading, then per sensor block its sums.

    The readings are taken in st.read_order (:func:`read_order`), tile by
    tile of the field: in sensor order a layout numbered along x first
    (every stride-th node) jumps a whole row of the field from one sensor
    to the next. The sums then run over the readings in sensor order, block
    by block, as before: the same numbers, bit for bit. Moving sensors
    keep the order of their starting nodes (right in any order; only the
    locality fades as they move).
    """
    for b, blk in ti.ndrange(st.B, st.n_blocks):
        for k in range(blk * st.block, ti.min((blk + 1) * st.block, st.n_sensors)):
            cells.read_sensor(st, b, st.read_order[k], n, p, st.par[b].noise_std)
    for b, blk in ti.ndrange(st.B, st.n_blocks):
        s_sum, n_safe, n_below = cells.sum_readings(st, b, blk * st.block, ti.min((blk + 1) * st.block, st.n_sensors))
        st.block_sum[b, blk] = s_sum
        st.block_safe[b, blk] = n_safe
        st.block_below[b, blk] = n_below


@ti.kernel
def cells_parallel(st: ti.template(), n: ti.i32):
    for b, r in ti.ndrange(st.B, st.n_robots):
        if control_due(st, b, n):
            cells.clear_cells(st, b, r)
            if ti.static(st.gabriel):
                cells.gabriel_robot(st, b, r)
    for b, blk in ti.ndrange(st.B, st.n_blocks):
        if control_due(st, b, n):
            n_over = 0
            for s in range(blk * st.block, ti.min((blk + 1) * st.block, st.n_sensors)):
                if ti.static(st.gabriel):
                    n_over += cells.assign_gabriel(st, b, s)
                else:
                    cells.assign_exact(st, b, s)
            st.block_overlap[b, blk] = n_over
    for b in range(st.B):
        if control_due(st, b, n):  # the sensors in 2+ cells, added block by block
            n_over = ti.f64(0.0)
            for blk in range(st.n_blocks):
                n_over += st.block_overlap[b, blk]
            st.overlap[b] = n_over / ti.max(st.n_sensors, 1)
    for b, r in ti.ndrange(st.B, st.n_robots):
        if control_due(st, b, n):
            cells.finish_centroid(st, b, r)
        st.cell_sum[b, r] = 0.0
    for b, s in ti.ndrange(st.B, st.n_sensors):
        cells.add_reading_to_cells(st, b, s)


@ti.kernel
def record_parallel(st: ti.template(), n: ti.i32, p: ti.i32, row: ti.i32, last: ti.i32):
    """Items 3-4: release rates and the row (the sums combined in order).

    The mass column of a step that goes on is the first substep's: that
    pass reads rho(t_n) anyway and sums each row's mass on the way
    (stencil.advance_field with mass=True), and close_step_parallel writes
    the column. Only the observation after the last step (last = 1), which
    no pass follows, reads the field for its mass here.
    """
    for b, i in ti.ndrange(st.B, st.nx):
        if last:
            st.mass_row[b, i] = diffusion.row_mass(st.rho, b, p, i, i == 0 or i == st.nx - 1)
        st.flux_row[b, i] = 0.0  # the substeps of step n add theirs (close_step_parallel)
    for b in range(st.B):
        release_on = releasing(st, b, n)
        if st.ipar[b].own_release == 0:  # else a controller wrote them (controllers.Hook)
            for r in range(st.n_robots):
                cells.release_rate(st, b, r, release_on)
        s_sum = ti.f64(0.0)
        n_safe = ti.f64(0.0)
        n_below = ti.f64(0.0)
        for blk in range(st.n_blocks):
            s_sum += st.block_sum[b, blk]
            n_safe += st.block_safe[b, blk]
            n_below += st.block_below[b, blk]
        write_row(st, b, row, n, 0.0, s_sum, n_safe, n_below)
        if last:
            mass_column(st, b, row)
        ledger_step(st, b, n)


@ti.func
def mass_column(st: ti.template(), b, row):
    """The row's mass: the rows' shares (st.mass_row) added in row order."""
    m = ti.f64(0.0)
    for i in range(st.nx):
        m += st.mass_row[b, i]
    st.series[b, row, C_MASS] = m * st.par[b].hx * st.par[b].hy


@ti.kernel
def set_own_release(st: ti.template(), on: ti.i32):
    """ipar.own_release of every member: the release rates come from a controller (1) or the law (0)."""
    for b in range(st.B):
        st.ipar[b].own_release = on


@ti.kernel
def substep_parallel(st: ti.template(), p: ti.i32, t: ti.f64, mass: ti.template()):
    """One field substep rho[:, p] -> rho[:, 1-p], sources at time t; with
    mass = 1 each row's share of the mass of rho[:, p] into st.mass_row.
    mass is fixed at compile time: with 0 the kernel runs on a State
    without st.mass_row too (the GPU driver's, in benchmarks/backend_bench.py)."""
    for b, i in ti.ndrange(st.B, st.nx):
        if ti.static(mass):
            st.mass_row[b, i] = diffusion.row_mass(st.rho, b, p, i, i == 0 or i == st.nx - 1)
        diffusion.diffuse_row(st.rho, st.par, st.bc, b, p, i)
        st.flux_row[b, i] = st.flux_row[b, i] + diffusion.row_inflow(st.rho, False, b, p, 0, st.par, st.bc, i, st.nx)
    for b in range(st.B):
        add_sources(st, b, 1 - p, t)


@ti.kernel
def robots_parallel(st: ti.template(), n: ti.i32, row: ti.i32):
    """Item 6, a thread per robot; the row's unavoidable count by integer
    atomics (exact in any order; no atomic add on an f64)."""
    for b in range(st.B):
        st.unavoidable_n[b] = 0
    for b, r in ti.ndrange(st.B, st.n_robots):
        if robot_step(st, b, r, n):
            ti.atomic_add(st.unavoidable_n[b], 1)
    for b in range(st.B):
        st.series[b, row, C_UNAVOIDABLE] = st.unavoidable_n[b]


@ti.kernel
def copy_rows(st: ti.template(), out: ti.types.ndarray(), m: ti.i32):
    """The first m rows of st.series into a NumPy array (B, m, columns)."""
    for b, k in ti.ndrange(st.B, m):
        for c in range(st.series.shape[2]):
            out[b, k, c] = st.series[b, k, c]


@ti.kernel
def upload(st: ti.template(), par: ti.types.ndarray(), ipar: ti.types.ndarray(),
           src: ti.types.ndarray(), src_flag: ti.types.ndarray(), ob: ti.types.ndarray(),
           ob_flag: ti.types.ndarray(), bc: ti.types.ndarray(), src_wp: ti.types.ndarray(), src_nwp: ti.types.ndarray(),
           ob_wp: ti.types.ndarray(), ob_nwp: ti.types.ndarray(),
           sensor_q: ti.types.ndarray(), sensor_ij: ti.types.ndarray(), sensor_t: ti.types.ndarray(),
           read_order: ti.types.ndarray(), pos: ti.types.ndarray(), comm: ti.types.ndarray()):
    """The whole set-up in one launch (one compiled kernel instead of one
    from_numpy per field, which dominated a warm start)."""
    I.load(st.par, par, I.REAL)
    I.load(st.ipar, ipar, I.INT)
    I.load(st.src, src, I.SOURCE)
    I.load(st.src_flag, src_flag, I.SOURCE_FLAG)
    I.load(st.ob, ob, I.OBSTACLE)
    I.load(st.ob_flag, ob_flag, I.OBSTACLE_FLAG)
    I.load(st.bc, bc, I.BOUNDARY)
    fields.load(st.src_wp, src_wp)
    fields.load(st.src_nwp, src_nwp)
    fields.load(st.ob_wp, ob_wp)
    fields.load(st.ob_nwp, ob_nwp)
    fields.load(st.sensor_q, sensor_q)
    fields.load(st.sensor_ij, sensor_ij)
    fields.load(st.sensor_t, sensor_t)
    fields.load(st.read_order, read_order)
    fields.load(st.pos, pos)
    fields.load(st.comm_radius, comm)
    fields.set_all(st.vel, 0)
    for b in range(st.B):
        st.overlap[b] = 0.0
        st.overflow[b] = 0
    for b, k in ti.ndrange(st.B, st.series.shape[1]):  # rows, not elements: Vulkan's dispatch cap
        for c in range(st.series.shape[2]):
            st.series[b, k, c] = 0.0


@ti.kernel
def fill_initial(st: ti.template(), b: ti.i32, kind: ti.i32, amplitude: ti.f64, cx: ti.f64, cy: ti.f64,
                 sigma: ti.f64, given: ti.types.ndarray()):
    """rho[b] at t = 0, written in place in the run's precision (no host copy
    of the grid): parity 0 the initial state (docs/model.md §1), zero,
    amplitude exp(-|x - c|^2 / (2 sigma^2)) at the nodes, or the array
    `given` (nx, ny), with the Dirichlet values holding from t = 0 (the
    stepping's corner rule); parity 1, the scratch, zero. Needs st.par and
    st.bc uploaded."""
    nx, ny = st.nx, st.ny
    hx, hy = st.par[b].hx, st.par[b].hy
    for i in range(nx):  # rows, not nodes: one thread per node overflows a Vulkan dispatch at 4096^2
        for j in range(ny):
            v = ti.f64(0.0)
            if kind == INITIAL_GAUSSIAN:
                x = i * hx
                y = j * hy
                r2 = (x - cx) ** 2 + (y - cy) ** 2
                v = amplitude * fmath.exp(-r2 / (2 * sigma ** 2))
            elif kind == INITIAL_ARRAY:
                v = ti.cast(given[i, j], ti.f64)
            fixed, val = diffusion.fixed_value(st.par, st.bc, b, i, j, nx, ny)
            if fixed:
                v = val
            st.rho[b, 0, i, j] = ti.cast(v, st.rho.dtype)
            st.rho[b, 1, i, j] = ti.cast(0.0, st.rho.dtype)


@ti.kernel
def copy_member_field(rho: ti.template(), b: ti.i32, p: ti.i32, out: ti.types.ndarray()):
    """out (nx, ny) = rho[b, p]: one member's field, without the whole batch."""
    for i in range(rho.shape[2]):  # rows, as in fill_initial
        for j in range(rho.shape[3]):
            out[i, j] = rho[b, p, i, j]


@ti.kernel
def init_cells(st: ti.template()):
    """Before the first control update the target is where the robot stands;
    the ledger's books are empty."""
    fields.set_all(st.ledger, 0)
    fields.set_all(st.released, 0)
    for b, r in ti.ndrange(st.B, st.n_robots):
        st.centroid[b, r, 0] = st.pos[b, r, 0]
        st.centroid[b, r, 1] = st.pos[b, r, 1]
        st.release[b, r] = 0.0
        st.cell_count[b, r] = 0
    fields.set_all(st.label, 0)
    fields.set_all(st.n_member, 0)
    for c in range(ti.static(fields.threads(st.B * st.n_sensors))):
        lo, hi = fields.chunk(c, st.B * st.n_sensors)
        for e in range(lo, hi):
            s = e % ti.static(max(st.n_sensors, 1))  # (no sensors: no iteration, and no division by 0 compiled)
            st.cell_members[e // ti.static(max(st.n_sensors, 1)), s] = s
    for b in range(st.B):
        # until the first control update every sensor is listed under robot
        # 0 (so it is read) with a count of 0 (so nothing is released)
        for r in range(st.n_robots + 1):
            st.cell_start[b, r] = 0 if r == 0 else st.n_sensors
