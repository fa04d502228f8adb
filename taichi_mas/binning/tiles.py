"""The sensor passes, one thread per tile: labels, cell moments and
per-robot partial sums of the readings, combined in a fixed order."""

import taichi as ti

from .. import cells, engine
from .. import params as I
from ..motion import vec2
from .grid import COMBINE_PARTS, REG_SLOTS, tile_box


# --- the sensor passes, one thread per tile ---------------------------------------------

@ti.func
def _nearest_in(st: ti.template(), cs: ti.template(), b, q, lo, n):
    """cells.nearest_robot over the list cs.cand[lo:lo+n] (in any order: a
    tie goes to the lower index explicitly); also the winner's position."""
    best = cs.cand[lo]
    k = 0
    best_d = (q - cells.robot_p(st, b, best)).norm_sqr()
    for a in range(1, n):
        r = cs.cand[lo + a]
        d = (q - cells.robot_p(st, b, r)).norm_sqr()
        if d < best_d or (d == best_d and r < best):
            best_d = d
            best = r
            k = a
    return best, k


@ti.func
def _nearest_reg(q, ri, rk, px, py, K: ti.template()):
    """The nearest to q of the first K robots of a register list sorted by
    index (entries past the list far away), with strict ``<`` as in
    cells.nearest_robot; and its position in the tile's list."""
    r = ri[0]
    k = rk[0]
    if ti.static(K > 1):
        best_d = (q - vec2(px[0], py[0])).norm_sqr()
        for a in ti.static(range(1, K)):
            d = (q - vec2(px[a], py[a])).norm_sqr()
            closer = d < best_d
            r = ti.select(closer, ri[a], r)
            k = ti.select(closer, rk[a], k)
            best_d = ti.select(closer, d, best_d)
    return r, k


@ti.func
def _sort_regs(ri, rk, px, py, K: ti.template()):
    """The first K register entries sorted by robot index (a sorting
    network: no branch on the data)."""
    for x in ti.static(range(K - 1)):
        for y in ti.static(range(K - 1 - x)):
            swap = ri[y] > ri[y + 1]
            ri[y], ri[y + 1] = ti.select(swap, ri[y + 1], ri[y]), ti.select(swap, ri[y], ri[y + 1])
            rk[y], rk[y + 1] = ti.select(swap, rk[y + 1], rk[y]), ti.select(swap, rk[y], rk[y + 1])
            px[y], px[y + 1] = ti.select(swap, px[y + 1], px[y]), ti.select(swap, px[y], px[y + 1])
            py[y], py[y + 1] = ti.select(swap, py[y + 1], py[y]), ti.select(swap, py[y], py[y + 1])
    return ri, rk, px, py


@ti.func
def _add_moments(st: ti.template(), cs: ti.template(), b, at, r, m, mx, my, c):
    """Into the partial sums of list entry at (the tile's own thread: no
    atomic), or, off the list (at < 0: a sensor outside its tile's widened
    box, which locating the sensors does not produce), straight into robot
    r's cell."""
    if at >= 0:
        cs.acc[at, 0] = cs.acc[at, 0] + m
        cs.acc[at, 1] = cs.acc[at, 1] + mx
        cs.acc[at, 2] = cs.acc[at, 2] + my
        cs.cnt[at] = cs.cnt[at] + c
    else:
        ti.atomic_add(st.cell_acc[b, r, 0], m)
        ti.atomic_add(st.cell_acc[b, r, 1], mx)
        ti.atomic_add(st.cell_acc[b, r, 2], my)
        ti.atomic_add(st.cell_count[b, r], c)


@ti.func
def _tile_regs(st: ti.template(), cs: ti.template(), b, lo, n):
    """Short lists (most) in registers, sorted by robot index: no load per
    candidate and sensor; entries past the list sort last and sit at
    1e300, never nearer."""
    far = ti.f64(1e300)
    ri = ti.Vector([2147483647] * REG_SLOTS, dt=ti.i32)
    rk = ti.Vector([-1] * REG_SLOTS, dt=ti.i32)
    px = ti.Vector([far] * REG_SLOTS, dt=ti.f64)
    py = ti.Vector([far] * REG_SLOTS, dt=ti.f64)
    for a in ti.static(range(REG_SLOTS)):
        if a < n:
            ri[a] = cs.cand[lo + a]
            rk[a] = a
            px[a] = st.pos[b, ri[a], 0]
            py[a] = st.pos[b, ri[a], 1]
    if n > 1 and n <= 4:
        ri, rk, px, py = _sort_regs(ri, rk, px, py, 4)
    elif n > 4 and n <= REG_SLOTS:
        ri, rk, px, py = _sort_regs(ri, rk, px, py, REG_SLOTS)
    return ri, rk, px, py


@ti.func
def _label(st: ti.template(), cs: ti.template(), b, q, inside, lo, n, ri, rk, px, py, K: ti.template()):
    """Sensor q's nearest robot and its list position (-1 off the list):
    the unrolled register scan over K >= n entries (entries past the list
    lose), K = 0: the list in memory; outside the tile's box or with no
    list, every robot."""
    r = 0
    k = -1
    if inside and n > 0:
        if ti.static(K == 0):
            r, k = _nearest_in(st, cs, b, q, lo, n)
        else:
            r, k = _nearest_reg(q, ri, rk, px, py, K)
    else:
        r = cells.nearest_robot(st, b, q)
    return r, k


@ti.func
def _sensor(st: ti.template(), bn: ti.template(), b, e, ax, bx, ay, by):
    """Sensor e of the tile order: its index, position, phi and whether it
    lies in its tile's box."""
    s = bn.sperm[e]
    q = cells.sensor_q(st, s)
    phi = cells.density(st.reading[b, s])
    inside = q[0] >= ax and q[0] <= bx and q[1] >= ay and q[1] <= by
    return s, q, phi, inside


@ti.func
def _exact_sweep(st: ti.template(), bn: ti.template(), cs: ti.template(), b, t, bt, lo, n,
                 ax, bx, ay, by, ri, rk, px, py, K: ti.template()):
    """Labels of tile t's sensors; their masses, moments and counts per list
    position. A run of sensors of one cell costs one slot update."""
    cur = -1
    cur_k = -1
    m = ti.f64(0.0)
    mx = ti.f64(0.0)
    my = ti.f64(0.0)
    cnt = 0
    for e in range(bn.sstart[t], bn.sstart[t + 1]):
        s, q, phi, inside = _sensor(st, bn, b, e, ax, bx, ay, by)
        r, k = _label(st, cs, b, q, inside, lo, n, ri, rk, px, py, K)
        st.label[b, s] = r
        if r != cur:
            if cur >= 0:
                _add_moments(st, cs, b, lo + cur_k if cur_k >= 0 else -1, cur, m, mx, my, cnt)
            cur = r
            cur_k = k
            m = 0.0
            mx = 0.0
            my = 0.0
            cnt = 0
        dm, dmx, dmy = cells.moments(phi, q)
        m += dm
        mx += dmx
        my += dmy
        cnt += 1
    if cur >= 0:
        _add_moments(st, cs, b, lo + cur_k if cur_k >= 0 else -1, cur, m, mx, my, cnt)


@ti.func
def _gabriel_sweep(st: ti.template(), bn: ti.template(), cs: ti.template(), b, t, bt, lo, n,
                   ax, bx, ay, by, ri, rk, px, py):
    """Labels and Gabriel cells of tile t's sensors; masses, moments and
    counts per position in the tile's Gabriel list; the overlap count."""
    glo = bn.gstart[bt]
    gn = bn.glen[bt]
    n_over = 0
    for e in range(bn.sstart[t], bn.sstart[t + 1]):
        s, q, phi, inside = _sensor(st, bn, b, e, ax, bx, ay, by)
        r = 0
        if n == 1:
            r, _ = _label(st, cs, b, q, inside, lo, n, ri, rk, px, py, 1)
        elif n == 2:
            r, _ = _label(st, cs, b, q, inside, lo, n, ri, rk, px, py, 2)
        elif n <= 4:
            r, _ = _label(st, cs, b, q, inside, lo, n, ri, rk, px, py, 4)
        elif n <= REG_SLOTS:
            r, _ = _label(st, cs, b, q, inside, lo, n, ri, rk, px, py, REG_SLOTS)
        else:
            r, _ = _label(st, cs, b, q, inside, lo, n, ri, rk, px, py, 0)
        st.label[b, s] = r
        a1 = gn
        if not inside:
            a1 = st.n_robots
        n_m = 0
        for a in range(a1):
            i = a
            if inside:
                i = cs.gcand[glo + a]
            if cells.in_gabriel_cell(st, b, i, q):
                if n_m < st.max_overlap:
                    st.member[b, s, n_m] = i
                else:
                    st.overflow[b] |= I.Overflow.OVERLAP
                n_m += 1
                dm, dmx, dmy = cells.moments(phi, q)
                _add_moments(st, cs, b, glo + a if inside else -1, i, dm, dmx, dmy, 1)
        st.n_member[b, s] = ti.min(n_m, st.max_overlap)
        if n_m > 1:
            n_over += 1
    return n_over


@ti.func
def _acc_list(st: ti.template(), bn: ti.template(), bt):
    """(start, length) of the list whose positions index tile bt's partial
    sums: the nearest-robot list, or with Gabriel cells the Gabriel list."""
    lo = bn.cstart[bt]
    n = bn.clen[bt]
    if ti.static(st.gabriel):
        lo = bn.gstart[bt]
        n = bn.glen[bt]
    return lo, n


@ti.func
def _acc_robot(st: ti.template(), cs: ti.template(), lo, k):
    r = 0
    if ti.static(st.gabriel):
        r = cs.gcand[lo + k]
    else:
        r = cs.cand[lo + k]
    return r


@ti.func
def tile_pass(st: ti.template(), bn: ti.template(), cs: ti.template(), b, t):
    """Labels (and Gabriel cells) of tile t's sensors, and the tile's
    partial masses, moments and counts per list position."""
    bt = b * bn.n_tiles + t
    lo = bn.cstart[bt]
    n = bn.clen[bt]
    lo_acc, n_acc = _acc_list(st, bn, bt)
    for k in range(lo_acc, lo_acc + n_acc):
        cs.acc[k, 0] = 0.0
        cs.acc[k, 1] = 0.0
        cs.acc[k, 2] = 0.0
        cs.cnt[k] = 0
    ax, bx, ay, by = tile_box(bn, b, t)
    ri, rk, px, py = _tile_regs(st, cs, b, lo, n)
    n_over = 0
    if ti.static(st.gabriel):
        n_over = _gabriel_sweep(st, bn, cs, b, t, bt, lo, n, ax, bx, ay, by, ri, rk, px, py)
    # one sensor loop per length class, the shortest unrolled scan that
    # covers the list (a branch per sensor on n cost 10 % at 16,384 robots)
    elif n == 1:
        _exact_sweep(st, bn, cs, b, t, bt, lo, n, ax, bx, ay, by, ri, rk, px, py, 1)
    elif n == 2:
        _exact_sweep(st, bn, cs, b, t, bt, lo, n, ax, bx, ay, by, ri, rk, px, py, 2)
    elif n <= 4 and n > 0:
        _exact_sweep(st, bn, cs, b, t, bt, lo, n, ax, bx, ay, by, ri, rk, px, py, 4)
    elif n <= REG_SLOTS and n > 0:
        _exact_sweep(st, bn, cs, b, t, bt, lo, n, ax, bx, ay, by, ri, rk, px, py, REG_SLOTS)
    else:
        _exact_sweep(st, bn, cs, b, t, bt, lo, n, ax, bx, ay, by, ri, rk, px, py, 0)
    bn.tover[bt] = n_over


@ti.func
def _position(a: ti.template(), lo, n, r):
    """Where robot r sits in the list a[lo:lo+n], or -1."""
    k = -1
    for x in range(n):
        if a[lo + x] == r:
            k = x
            break
    return k


@ti.func
def _add_sum(st: ti.template(), cs: ti.template(), b, lo, k, r, v):
    """Into list entry lo + k's partial sum, or off the list (k < 0, as in
    _add_moments) into robot r's."""
    if k >= 0:
        cs.acc[lo + k, 0] = cs.acc[lo + k, 0] + v
    else:
        ti.atomic_add(st.cell_sum[b, r], v)


@ti.func
def tile_sums(st: ti.template(), bn: ti.template(), cs: ti.template(), b, t):
    """Tile t's reading sums per list position (docs/model.md §7)."""
    bt = b * bn.n_tiles + t
    lo, n = _acc_list(st, bn, bt)
    for k in range(lo, lo + n):
        cs.acc[k, 0] = 0.0
    if ti.static(st.gabriel):
        for e in range(bn.sstart[t], bn.sstart[t + 1]):
            s = bn.sperm[e]
            v = ti.cast(st.reading[b, s], ti.f64)
            for a in range(st.n_member[b, s]):
                i = st.member[b, s, a]
                _add_sum(st, cs, b, lo, _position(cs.gcand, lo, n, i), i, v)
    else:
        cur = -1
        acc = ti.f64(0.0)
        for e in range(bn.sstart[t], bn.sstart[t + 1]):
            s = bn.sperm[e]
            r = st.label[b, s]
            if r != cur:
                if cur >= 0:
                    _add_sum(st, cs, b, lo, _position(cs.cand, lo, n, cur), cur, acc)
                cur = r
                acc = 0.0
            acc += ti.cast(st.reading[b, s], ti.f64)
        if cur >= 0:
            _add_sum(st, cs, b, lo, _position(cs.cand, lo, n, cur), cur, acc)


@ti.func
def tile_used(bn: ti.template(), t):
    return t < bn.grid[0].tiles_x * bn.grid[0].tiles_y and bn.sstart[t + 1] > bn.sstart[t]


@ti.func
def _combine_part(st: ti.template(), bn: ti.template(), cs: ti.template(), b, j, what: ti.template()):
    """Part j of member b: the partials of its share of the tiles (a band of
    tile rows), added in tile order into part (b, j).
    what = 0: masses, moments, counts, overlap; 1: reading sums."""
    bj = b * COMBINE_PARTS + j
    for r in range(st.n_robots):
        for a in ti.static(range(4)):
            bn.cpart[bj, r, a] = 0.0
    n_over = 0
    for t in range(j * bn.n_tiles // COMBINE_PARTS, (j + 1) * bn.n_tiles // COMBINE_PARTS):
        if tile_used(bn, t):
            bt = b * bn.n_tiles + t
            lo, n = _acc_list(st, bn, bt)
            for k in range(n):
                r = _acc_robot(st, cs, lo, k)
                if ti.static(what == 0):
                    bn.cpart[bj, r, 0] = bn.cpart[bj, r, 0] + cs.acc[lo + k, 0]
                    bn.cpart[bj, r, 1] = bn.cpart[bj, r, 1] + cs.acc[lo + k, 1]
                    bn.cpart[bj, r, 2] = bn.cpart[bj, r, 2] + cs.acc[lo + k, 2]
                    bn.cpart[bj, r, 3] = bn.cpart[bj, r, 3] + ti.cast(cs.cnt[lo + k], ti.f64)
                else:
                    bn.cpart[bj, r, 0] = bn.cpart[bj, r, 0] + cs.acc[lo + k, 0]
            if ti.static(what == 0):
                n_over += bn.tover[bt]
    bn.opart[bj] = n_over


@ti.func
def combine(st: ti.template(), bn: ti.template(), cs: ti.template(), what: ti.template(), due: ti.template()):
    """The tiles' partials into the cells: COMBINE_PARTS bands of tiles in
    parallel, then per robot the bands in order (a fixed order: the same
    sums on every run and for every batch size).
    what = 0: masses, moments, counts, overlap; 1: reading sums."""
    # few heavy iterations: spread them (see engine.SPREAD)
    spread = ti.static(max(1, engine.SPREAD // (st.B * COMBINE_PARTS)))
    for it in range(st.B * COMBINE_PARTS * spread):
        if it % spread == 0:
            b = it // spread // COMBINE_PARTS
            if not ti.static(due) or bn.due[b]:
                _combine_part(st, bn, cs, b, it // spread % COMBINE_PARTS, what)
    for b, r in ti.ndrange(st.B, st.n_robots):
        if not ti.static(due) or bn.due[b]:
            for j in ti.static(range(COMBINE_PARTS)):
                bj = b * COMBINE_PARTS + j
                if ti.static(what == 0):
                    st.cell_acc[b, r, 0] = st.cell_acc[b, r, 0] + bn.cpart[bj, r, 0]
                    st.cell_acc[b, r, 1] = st.cell_acc[b, r, 1] + bn.cpart[bj, r, 1]
                    st.cell_acc[b, r, 2] = st.cell_acc[b, r, 2] + bn.cpart[bj, r, 2]
                    st.cell_count[b, r] = st.cell_count[b, r] + ti.cast(bn.cpart[bj, r, 3], ti.i32)
                else:
                    st.cell_sum[b, r] = st.cell_sum[b, r] + bn.cpart[bj, r, 0]
            if ti.static(what == 0):
                cells.finish_centroid(st, b, r)
    if ti.static(what == 0):
        for b in range(st.B):
            if bn.due[b]:
                n_over = 0
                for j in range(COMBINE_PARTS):
                    n_over += bn.opart[b * COMBINE_PARTS + j]
                st.overlap[b] = ti.cast(n_over, ti.f64) / ti.max(st.n_sensors, 1)
