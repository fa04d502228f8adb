"""Sensors, Voronoi cells, centroids and the release law (docs/model.md §5-7).

Per-item functions on one member ``b``: a sensor ``s`` or a robot ``r``. The
drivers loop over them: serially (fused kernel), per tile (binning) or per
item with the sums in drivers/prims.py (GPU); every sum is in f64.

- reading:   bilinear rho at the sensor, plus optional seeded Gaussian noise;
- exact:     the sensor belongs to the nearest robot, ties to the lower index;
- gabriel:   robot i hears robots within R_i; j is a Voronoi neighbour when no
             other heard robot lies strictly inside the disk on p_i p_j; the
             cell is the domain cut by the bisectors to those neighbours,
             r_i the largest distance from p_i to its vertices; its sensors
             are those within r_i and on p_i's side (or on) every bisector.
             Cells can overlap: a sensor keeps a short list of its robots.
- centroid:  c_i = sum phi q / sum phi with phi = max(reading, 0); c_i = p_i
             when the cell mass is <= 1e-12 (paper eq. 2 discretised);
- release:   u_i = max(0, K_c * mean reading of cell i), 0 for an empty cell.
"""


import taichi as ti

from . import fmath
from . import params as I
from .motion import vec2

MASS_EPS = 1e-12


# --- counter-based noise: the same numbers in a batch or alone -------------

@ti.func
def _mix(x):
    x ^= x >> ti.u32(16)
    x *= ti.u32(0x7FEB352D)
    x ^= x >> ti.u32(15)
    x *= ti.u32(0x846CA68B)
    x ^= x >> ti.u32(16)
    return x


@ti.func
def _uniform(h):
    return (ti.cast(h >> ti.u32(8), ti.f64) + 0.5) * (1.0 / 16777216.0)


@ti.func
def gaussian(seed, n, s):
    """A standard normal number fixed by (seed, step, sensor): Box-Muller."""
    h = _mix(ti.cast(seed, ti.u32) ^ _mix(ti.cast(n, ti.u32) ^ _mix(ti.cast(s, ti.u32) + ti.u32(0x9E3779B9))))
    h2 = _mix(h ^ ti.u32(0x85EBCA6B))
    u1 = _uniform(h)
    u2 = _uniform(h2)
    return ti.sqrt(-2.0 * fmath.log(u1)) * fmath.cos(6.283185307179586 * u2)


# --- sensors ----------------------------------------------------------------

@ti.func
def read_sensor(st: ti.template(), b, s, n, p, noise_sd):
    """reading[b, s] at step n from rho[b, p]; returns it as f64."""
    i0 = st.sensor_ij[s, 0]
    j0 = st.sensor_ij[s, 1]
    r = ti.cast(st.rho[b, p, i0, j0], ti.f64)
    if ti.static(not st.sensors_on_nodes):  # the paper's sensors sit on nodes: one load
        tx = st.sensor_t[s, 0]
        ty = st.sensor_t[s, 1]
        r = (1.0 - tx) * (1.0 - ty) * r \
            + tx * (1.0 - ty) * ti.cast(st.rho[b, p, i0 + 1, j0], ti.f64) \
            + (1.0 - tx) * ty * ti.cast(st.rho[b, p, i0, j0 + 1], ti.f64) \
            + tx * ty * ti.cast(st.rho[b, p, i0 + 1, j0 + 1], ti.f64)
    if ti.static(st.noisy):  # compiled only where some member has noise
        if noise_sd > 0.0:
            r += noise_sd * gaussian(st.ipar[b].noise_seed, n, s)
    st.reading[b, s] = ti.cast(r, st.reading.dtype)
    out = r
    if ti.static(st.reading.dtype != ti.f64):
        out = ti.cast(st.reading[b, s], ti.f64)  # what was stored: the f32 reading
    return out


@ti.func
def is_safe(r, lo, hi):
    return 1 if (r >= lo and r <= hi) else 0


@ti.func
def is_below(r, lo):
    """An overdosed sensor: its reading under the safe band."""
    return 1 if r < lo else 0


@ti.func
def read_sensors(st: ti.template(), b, s0, s1, n, p):
    """Readings s0 .. s1-1 of member b at step n, in sensor order: their
    sum, and how many are safe and how many overdosed."""
    sd = st.par[b].noise_std
    for s in range(s0, s1):
        read_sensor(st, b, s, n, p, sd)
    return sum_readings(st, b, s0, s1)


@ti.func
def sum_readings(st: ti.template(), b, s0, s1):
    """What read_sensors returns, from the readings already taken (st.reading)."""
    lo = st.par[b].safe_min
    hi = st.par[b].safe_max
    s_sum = ti.f64(0.0)
    n_safe = 0
    n_below = 0
    for s in range(s0, s1):
        r = ti.cast(st.reading[b, s], ti.f64)  # as read_sensor returned it: in f32 runs the stored f32
        s_sum += r
        n_safe += is_safe(r, lo, hi)
        n_below += is_below(r, lo)
    return s_sum, n_safe, n_below


@ti.func
def sensor_q(st: ti.template(), s):
    return vec2(st.sensor_q[s, 0], st.sensor_q[s, 1])


@ti.func
def robot_p(st: ti.template(), b, r):
    return vec2(st.pos[b, r, 0], st.pos[b, r, 1])


# --- exact Voronoi cells ------------------------------------------------------

@ti.func
def nearest_robot(st: ti.template(), b, q):
    """Index of the robot nearest to q; ties go to the lower index (strict <)."""
    best = 0
    best_d = (q - robot_p(st, b, 0)).norm_sqr()
    for r in range(1, st.n_robots):
        d = (q - robot_p(st, b, r)).norm_sqr()
        if d < best_d:
            best_d = d
            best = r
    return best


@ti.func
def clear_cells(st: ti.template(), b, r):
    st.cell_acc[b, r, 0] = 0.0
    st.cell_acc[b, r, 1] = 0.0
    st.cell_acc[b, r, 2] = 0.0
    st.cell_count[b, r] = 0


@ti.func
def density(reading):
    """phi = max(reading, 0), in f64: what a sensor weighs in its cell's
    centroid (docs/model.md §6); a negative (overdosed) reading weighs nothing."""
    return ti.max(ti.cast(reading, ti.f64), 0.0)


@ti.func
def moments(phi, q):
    """A sensor's share of its cell's moments at q: (phi, phi x, phi y); the
    centroid is their sums' ratio (finish_centroid)."""
    return phi, phi * q[0], phi * q[1]


@ti.func
def _accumulate(st: ti.template(), b, r, s, phi, q):
    m, mx, my = moments(phi, q)
    st.cell_acc[b, r, 0] += m
    st.cell_acc[b, r, 1] += mx
    st.cell_acc[b, r, 2] += my
    st.cell_count[b, r] += 1


@ti.func
def label_exact(st: ti.template(), b, s):
    """label[b, s]: the robot whose exact cell holds sensor s."""
    r = nearest_robot(st, b, sensor_q(st, s))
    st.label[b, s] = r
    return r


@ti.func
def assign_exact(st: ti.template(), b, s):
    r = label_exact(st, b, s)
    phi = density(st.reading[b, s])
    _accumulate(st, b, r, s, phi, sensor_q(st, s))


@ti.func
def finish_centroid(st: ti.template(), b, r):
    m = st.cell_acc[b, r, 0]
    if m > ti.f64(MASS_EPS):
        st.centroid[b, r, 0] = st.cell_acc[b, r, 1] / m
        st.centroid[b, r, 1] = st.cell_acc[b, r, 2] / m
    else:
        st.centroid[b, r, 0] = st.pos[b, r, 0]
        st.centroid[b, r, 1] = st.pos[b, r, 1]


# --- Gabriel-graph cells (paper Sec. IV-A) --------------------------------------

@ti.func
def clip_cell(st: ti.template(), b, i, pi, n_nb):
    """Robot i's cell: the domain rectangle clipped by the bisector
    half-plane towards each of its n_nb neighbours (Sutherland-Hodgman on
    st.poly), and r_i, the largest distance from p_i to a vertex."""
    Lx = st.par[b].lx
    Ly = st.par[b].ly
    src = 0
    st.poly[b, i, 0, 0, 0] = 0.0
    st.poly[b, i, 0, 0, 1] = 0.0
    st.poly[b, i, 0, 1, 0] = Lx
    st.poly[b, i, 0, 1, 1] = 0.0
    st.poly[b, i, 0, 2, 0] = Lx
    st.poly[b, i, 0, 2, 1] = Ly
    st.poly[b, i, 0, 3, 0] = 0.0
    st.poly[b, i, 0, 3, 1] = Ly
    nv = 4
    for a in range(n_nb):
        pj = robot_p(st, b, st.neighbour[b, i, a])
        m = 0.5 * (pi + pj)
        d = pj - pi
        dst = 1 - src
        out = 0
        for v in range(nv):
            va = vec2(st.poly[b, i, src, v, 0], st.poly[b, i, src, v, 1])
            w = (v + 1) % nv
            vb = vec2(st.poly[b, i, src, w, 0], st.poly[b, i, src, w, 1])
            da = (va - m).dot(d)
            db = (vb - m).dot(d)
            if da <= 0.0:
                st.poly[b, i, dst, out, 0] = va[0]
                st.poly[b, i, dst, out, 1] = va[1]
                out += 1
            if (da <= 0.0) != (db <= 0.0):
                x = va + (da / (da - db)) * (vb - va)
                st.poly[b, i, dst, out, 0] = x[0]
                st.poly[b, i, dst, out, 1] = x[1]
                out += 1
        nv = out
        src = dst
    r2 = ti.f64(0.0)
    for v in range(nv):
        r2 = ti.max(r2, (vec2(st.poly[b, i, src, v, 0], st.poly[b, i, src, v, 1]) - pi).norm_sqr())
    st.cell_radius[b, i] = ti.sqrt(r2)
    st.n_vertex[b, i] = nv
    st.poly_side[b, i] = src


@ti.func
def gabriel_robot(st: ti.template(), b, i):
    """Neighbours of robot i and its cell radius r_i (polygon clipping)."""
    pi = robot_p(st, b, i)
    R2 = st.comm_radius[b, i] * st.comm_radius[b, i]
    n_nb = 0
    for j in range(st.n_robots):
        pj = robot_p(st, b, j)
        if j != i and (pj - pi).norm_sqr() <= R2:
            m = 0.5 * (pi + pj)
            rad2 = 0.25 * (pj - pi).norm_sqr()
            empty = True
            for k in range(st.n_robots):
                pk = robot_p(st, b, k)
                if k != i and k != j and (pk - pi).norm_sqr() <= R2 and (pk - m).norm_sqr() < rad2:
                    empty = False
            if empty:
                if n_nb < st.max_neighbours:
                    st.neighbour[b, i, n_nb] = j
                else:
                    st.overflow[b] |= I.Overflow.NEIGHBOURS
                n_nb += 1
    n_nb = ti.min(n_nb, st.max_neighbours)
    st.n_neighbour[b, i] = n_nb
    clip_cell(st, b, i, pi, n_nb)


@ti.func
def in_gabriel_cell(st: ti.template(), b, i, q):
    pi = robot_p(st, b, i)
    di = (q - pi).norm_sqr()
    rr = st.cell_radius[b, i]
    # f64 literals: in an f32 build plain ones would round 1 + 1e-12 to 1 and 1e-300 to 0
    inside = di <= rr * rr * ti.f64(1.0 + 1e-12) + ti.f64(1e-300)
    for a in range(st.n_neighbour[b, i]):
        if inside:
            # the same squared-distance comparison as the exact cells, so that
            # a Gabriel cell contains the exact cell to the last bit
            if (q - robot_p(st, b, st.neighbour[b, i, a])).norm_sqr() < di:
                inside = False
    return inside


@ti.func
def _gabriel_membership(st: ti.template(), b, s, accumulate: ti.template()):
    """member[b, s, :], n_member[b, s] and label[b, s] of sensor s; with
    accumulate, its reading also added to every cell that holds it (past
    max_overlap too: the overflow stops the run, and its counts say how far
    over it was). 1 if s is in more than one cell."""
    q = sensor_q(st, s)
    phi = density(st.reading[b, s])
    n_m = 0
    for i in range(st.n_robots):
        if in_gabriel_cell(st, b, i, q):
            if n_m < st.max_overlap:
                st.member[b, s, n_m] = i
            else:
                st.overflow[b] |= I.Overflow.OVERLAP
            n_m += 1
            if ti.static(accumulate):
                _accumulate(st, b, i, s, phi, q)
    st.n_member[b, s] = ti.min(n_m, st.max_overlap)
    st.label[b, s] = nearest_robot(st, b, q)
    return 1 if n_m > 1 else 0


@ti.func
def gabriel_members(st: ti.template(), b, s):
    """The membership of sensor s, without its sums (the GPU driver sums each cell's list)."""
    return _gabriel_membership(st, b, s, False)


@ti.func
def assign_gabriel(st: ti.template(), b, s):
    return _gabriel_membership(st, b, s, True)


@ti.func
def build_cell_lists(st: ti.template(), b):
    """Counting sort of the sensors by cell (CSR: cell_start, cell_members).

    The fused driver then sums each cell's readings with a local accumulator
    instead of a read-modify-write per sensor on a field.
    """
    acc = 0
    for r in range(st.n_robots):
        st.cell_start[b, r] = acc
        st.cell_fill[b, r] = acc
        acc += st.cell_count[b, r]
    st.cell_start[b, st.n_robots] = acc
    for s in range(st.n_sensors):
        if ti.static(st.gabriel):
            for a in range(st.n_member[b, s]):
                r = st.member[b, s, a]
                st.cell_members[b, st.cell_fill[b, r]] = s
                st.cell_fill[b, r] += 1
        else:
            r = st.label[b, s]
            st.cell_members[b, st.cell_fill[b, r]] = s
            st.cell_fill[b, r] += 1


# --- release law (docs/model.md §7) -------------------------------------------------------

@ti.func
def add_reading_to_cells(st: ti.template(), b, s):
    r = ti.cast(st.reading[b, s], ti.f64)
    if ti.static(st.gabriel):
        for a in range(st.n_member[b, s]):
            st.cell_sum[b, st.member[b, s, a]] += r
    else:
        st.cell_sum[b, st.label[b, s]] += r


@ti.func
def release_rate(st: ti.template(), b, r, active):
    u = ti.f64(0.0)
    cnt = st.cell_count[b, r]
    if active and cnt > 0:
        u = ti.max(0.0, st.par[b].k_c * st.cell_sum[b, r] / cnt)
    st.release[b, r] = u
