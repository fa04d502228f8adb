"""The field: explicit Euler on the 5-point Laplacian (docs/model.md §1-4).

    rho' = rho + dt_s * (k * L(rho) + f_d + f_c)

``rho`` has shape (B, 2, nx, ny): member, ping-pong parity, node (i, j) at
(i*hx, j*hy), j fastest in memory. Robin sides use the ghost node
``rho_g = rho_(b-1) + 2h (C1 + C2 rho_b)``; Dirichlet nodes hold C (the y side
wins where two Dirichlet sides meet). Point sources add mass A*dt_s per
substep, splatted bilinearly and divided by the trapezoid area w*hx*hy, so the
trapezoid mass M = sum w rho hx hy gains exactly A*dt_s.

The functions here work on one member and one row; :mod:`taichi_mas.engine`
either loops over them serially inside one kernel (small grids, batches) or
launches them in parallel over rows (large grids).
"""


import taichi as ti

from . import fmath
from .params import X0, X1, Y0, Y1


@ti.func
def is_dirichlet(bc: ti.template(), b, side, n):
    """Node n along `side` (j on an x side, i on a y side) holds a Dirichlet value."""
    return bc[b, side, n].dirichlet == 1.0


@ti.func
def fixed_value(par: ti.template(), bc: ti.template(), b, i, j, nx, ny):
    """(is node (i, j) Dirichlet, its value), with the corner rule of
    docs/model.md §3: the y side's condition at the node first, then the x side's."""
    fixed = False
    val = ti.f64(0.0)
    if (j == 0 and is_dirichlet(bc, b, Y0, i)) or (j == ny - 1 and is_dirichlet(bc, b, Y1, i)):
        fixed = True
        val = bc[b, Y0 if j == 0 else Y1, i].c
    elif (i == 0 and is_dirichlet(bc, b, X0, j)) or (i == nx - 1 and is_dirichlet(bc, b, X1, j)):
        fixed = True
        val = bc[b, X0 if i == 0 else X1, j].c
    return fixed, val


# --- the boundary rule of docs/model.md §3, for both field paths -------------------
# (diffuse_row here; stencil.update_row and stencil.y_ends for large grids).
# Every condition is read per node (bc[b, side, n]): a side's segments
# (taichi_mas.boundary) are rows of that table like any other.

@ti.func
def side_value(bc: ti.template(), b, side, n, real: ti.template()):
    """C of Dirichlet node n along `side`, in the field's precision."""
    return ti.cast(bc[b, side, n].c, real)


@ti.func
def robin_ghost(bc: ti.template(), b, side, n, h, real: ti.template()):
    """(g, a): the ghost node beyond Robin node n of `side` is
    rho_inner + g + a rho_b, g = 2h C1 and a = 2h C2 (d rho/dn = C1 + C2 rho
    by central differences)."""
    return ti.cast(2.0 * h * bc[b, side, n].c1, real), ti.cast(2.0 * h * bc[b, side, n].c2, real)


@ti.func
def x_ghost(par: ti.template(), bc: ti.template(), b, i, j, nx, real: ti.template()):
    """(gx, ax) of node (i, j): the x ghost terms at i = 0 and nx-1, zero inside."""
    hx = par[b].hx
    gx = ti.cast(0.0, real)
    ax = ti.cast(0.0, real)
    if i == 0:
        gx, ax = robin_ghost(bc, b, X0, j, hx, real)
    if i == nx - 1:
        gx, ax = robin_ghost(bc, b, X1, j, hx, real)
    return gx, ax


@ti.func
def x_fixed(bc: ti.template(), b, i, j, nx):
    """Node (i, j) lies on an x side that is Dirichlet there."""
    return (i == 0 and is_dirichlet(bc, b, X0, j)) or (i == nx - 1 and is_dirichlet(bc, b, X1, j))


@ti.func
def interior_node(c, xm, xp, ym, yp, cx, cy):
    """One explicit Euler substep of the interior five-point stencil
    (docs/model.md §2): c + cx (xm + xp - 2c) + cy (ym + yp - 2c), with
    cx = k dt_s / hx^2, cy = k dt_s / hy^2. Scalars or vectors of nodes
    (stencil.interior hands it W nodes at once)."""
    return c + cx * (xm + xp - 2 * c) + cy * (ym + yp - 2 * c)


@ti.func
def edge_node(c, xm, xp, gx, ax, ym, yp, cx, cy):
    """One node with j inside: explicit Euler with the x ghost terms folded
    in (zero off the x sides), so the row loop has no branch."""
    lap_x = xm + xp + gx + ax * c - 2 * c
    lap_y = ym + yp - 2 * c
    return c + cx * lap_x + cy * lap_y


@ti.func
def x_side_node(par: ti.template(), bc: ti.template(), b, i, j, nx, c, xm, xp, ym, yp, cx, cy,
                real: ti.template()):
    """Node (i, j) of row 0 or nx-1, j inside: the x side's value where the
    side is Dirichlet at j, else edge_node with the Robin ghost at j."""
    out = c
    if x_fixed(bc, b, i, j, nx):
        out = side_value(bc, b, X0 if i == 0 else X1, j, real)
    else:
        gx, ax = x_ghost(par, bc, b, i, j, nx, real)
        out = edge_node(c, xm, xp, gx, ax, ym, yp, cx, cy)
    return out


@ti.func
def y_end_node(par: ti.template(), bc: ti.template(), b, e, c, xm, xp, yn, cx, cy, i, nx, ny,
               real: ti.template()):
    """Node j = 0 (e = 0) or ny-1 (e = 1) of row i after the substep, from its
    value c, its x neighbours xm, xp and its y neighbour yn inside: where the
    y side is Dirichlet at i it wins (corners included), then an x side
    Dirichlet there, else the Robin ghost in y (and in x at i = 0, nx-1)."""
    side = Y0 if e == 0 else Y1
    j = 0 if e == 0 else ny - 1
    out = ti.cast(0.0, real)
    if is_dirichlet(bc, b, side, i):
        out = side_value(bc, b, side, i, real)
    elif x_fixed(bc, b, i, j, nx):
        out = side_value(bc, b, X0 if i == 0 else X1, j, real)
    else:
        gx, ax = x_ghost(par, bc, b, i, j, nx, real)
        gy, ay = robin_ghost(bc, b, side, i, par[b].hy, real)
        lap_x = xm + xp + gx + ax * c - 2 * c
        lap_y = 2 * yn + gy + ay * c - 2 * c
        out = c + cx * lap_x + cy * lap_y
    return out


@ti.func
def row_terms(rho: ti.template(), par: ti.template(), b, i):
    """What every node of row i shares in a substep: the coefficients
    cx = k dt_s / hx^2, cy = k dt_s / hy^2 and the x-neighbour rows (at a
    side the missing one is the ghost: the inner neighbour again, plus
    x_ghost's terms)."""
    real = rho.dtype
    nx = ti.static(rho.shape[2])
    k = par[b].k
    dt_s = par[b].dt_s
    hx = par[b].hx
    hy = par[b].hy
    cx = ti.cast(k * dt_s / (hx * hx), real)
    cy = ti.cast(k * dt_s / (hy * hy), real)
    im = i - 1
    ip = i + 1
    if i == 0:
        im = 1
    if i == nx - 1:
        ip = nx - 2
    return cx, cy, im, ip


@ti.func
def diffuse_node(rho: ti.template(), par: ti.template(), bc: ti.template(), b, p, i, j):
    """Node (i, j) of one substep, rho[b, 1-p] from rho[b, p]: what
    diffuse_row computes for it, one node per call (the GPU driver's stencil)."""
    real = rho.dtype
    nx = ti.static(rho.shape[2])
    ny = ti.static(rho.shape[3])
    cx, cy, im, ip = row_terms(rho, par, b, i)
    c = rho[b, p, i, j]
    out = c
    if j == 0 or j == ny - 1:
        e = 0 if j == 0 else 1
        jn = 1 if j == 0 else ny - 2
        out = y_end_node(par, bc, b, e, c, rho[b, p, im, j], rho[b, p, ip, j], rho[b, p, i, jn], cx, cy, i, nx, ny,
                         real)
    elif i == 0 or i == nx - 1:
        out = x_side_node(par, bc, b, i, j, nx, c, rho[b, p, im, j], rho[b, p, ip, j], rho[b, p, i, j - 1],
                          rho[b, p, i, j + 1], cx, cy, real)
    else:
        out = interior_node(c, rho[b, p, im, j], rho[b, p, ip, j], rho[b, p, i, j - 1], rho[b, p, i, j + 1], cx, cy)
    rho[b, 1 - p, i, j] = out


@ti.func
def diffuse_row(rho: ti.template(), par: ti.template(), bc: ti.template(), b, p, i):
    """Row i of one substep: rho[b, 1-p, i, :] from rho[b, p, :, :]."""
    real = rho.dtype
    nx = ti.static(rho.shape[2])
    ny = ti.static(rho.shape[3])
    q = 1 - p
    cx, cy, im, ip = row_terms(rho, par, b, i)
    if i == 0 or i == nx - 1:
        for j in range(1, ny - 1):
            c = rho[b, p, i, j]
            rho[b, q, i, j] = x_side_node(par, bc, b, i, j, nx, c, rho[b, p, im, j], rho[b, p, ip, j],
                                          rho[b, p, i, j - 1], rho[b, p, i, j + 1], cx, cy, real)
    else:
        for j in range(1, ny - 1):
            c = rho[b, p, i, j]
            rho[b, q, i, j] = interior_node(c, rho[b, p, im, j], rho[b, p, ip, j], rho[b, p, i, j - 1],
                                            rho[b, p, i, j + 1], cx, cy)
    for e in ti.static(range(2)):  # the two y-ends of the row
        j = 0 if e == 0 else ny - 1
        jn = 1 if e == 0 else ny - 2
        rho[b, q, i, j] = y_end_node(par, bc, b, e, rho[b, p, i, j], rho[b, p, im, j], rho[b, p, ip, j],
                                     rho[b, p, i, jn], cx, cy, i, nx, ny, real)


# --- the ledger's boundary term (docs/model.md §13) ----------------------------------

@ti.func
def node_inflow(par: ti.template(), bc: ti.template(), b, i, j, v, nx, ny, real: ti.template()):
    """The mass one substep brings into the field through node (i, j), whose
    value before the substep is v: zero inside; at a Robin node the ghost
    node's surplus, k dt_s (C1 + C2 v) / h per unit of the node's area in
    that direction; next to a Dirichlet node the exchange with it,
    k dt_s (C - v) / h^2. Summed with the trapezoid weights over all nodes
    this is the substep's change of the mass M, because the scheme's other
    terms cancel pairwise (the ghost node's factor 2 against the half
    weight of an edge node). The coefficients are the scheme's own, in the
    field's precision `real` (row_terms, robin_ghost, side_value), so an
    f32 run's books hold its f32 constants, not their f64 originals."""
    fixed, _ = fixed_value(par, bc, b, i, j, nx, ny)
    out = ti.f64(0.0)
    if not fixed:
        hx = par[b].hx
        hy = par[b].hy
        kd = par[b].k * par[b].dt_s
        acc = ti.f64(0.0)
        for d in range(4):  # -x, +x, -y, +y (a loop, not unrolled: one copy of fixed_value below)
            ii = i + (-1 if d == 0 else (1 if d == 1 else 0))
            jj = j + (-1 if d == 2 else (1 if d == 3 else 0))
            h = hx if d < 2 else hy
            cd = ti.cast(ti.cast(kd / (h * h), real), ti.f64)  # cx or cy of row_terms
            if ii < 0 or ii >= nx or jj < 0 or jj >= ny:  # on a Robin side (a Dirichlet one fixes the node)
                side = X0 if d == 0 else (X1 if d == 1 else (Y0 if d == 2 else Y1))
                g, a = robin_ghost(bc, b, side, j if d < 2 else i, h, real)
                acc += cd * (ti.cast(g, ti.f64) + ti.cast(a, ti.f64) * v)
            else:
                nfixed, c = fixed_value(par, bc, b, ii, jj, nx, ny)
                if nfixed:
                    acc += cd * (ti.cast(ti.cast(c, real), ti.f64) - v)
        out = trapezoid_weight(i, j, nx, ny) * hx * hy * acc
    return out


@ti.func
def row_inflow(src: ti.template(), flat: ti.template(), b, p, row, par: ti.template(), bc: ti.template(), i,
               nx: ti.template()):
    """sum_j node_inflow over row i, from src before the substep: row `row`
    of src's flat (rows, ny) view (flat, the stencil's addressing) or
    src[b, p, i, :]; nx, the grid's rows. Only the rows next to an x side
    and the two nodes next to each y side can be non-zero, so only they are
    visited (none where the walls are zero-flux all round, the paper's:
    every term would be exactly 0)."""
    ny = ti.static(src.shape[3])
    acc = ti.f64(0.0)
    if par[b].walls_open != 0.0:  # boundary.closed, from the member's table
        every = i <= 1 or i >= nx - 2
        if ti.static(ny <= 4):
            every = True  # the 4 columns would repeat one
        for q in range(ny if every else 4):
            j = q
            if not every and q >= 2:
                j = ny - 4 + q  # 0, 1, ny-2, ny-1
            acc += node_inflow(par, bc, b, i, j, _value(src, flat, b, p, row, i, j), nx, ny, src.dtype)
    return acc


@ti.func
def _value(src: ti.template(), flat: ti.template(), b, p, row, i, j):
    v = ti.f64(0.0)
    if ti.static(flat):
        v = ti.cast(src[0, 0, row, j], ti.f64)
    else:
        v = ti.cast(src[b, p, i, j], ti.f64)
    return v


@ti.func
def trapezoid_weight(i, j, nx, ny):
    wx = 0.5 if (i == 0 or i == nx - 1) else 1.0
    wy = 0.5 if (j == 0 or j == ny - 1) else 1.0
    return wx * wy


@ti.func
def splat_cell(hx, hy, x, y, nx, ny):
    """The grid cell (i0, j0) holding (x, y) and the fractions (tx, ty) in it."""
    fx = x / hx
    fy = y / hy
    i0 = ti.min(ti.max(ti.cast(ti.floor(fx), ti.i32), 0), nx - 2)
    j0 = ti.min(ti.max(ti.cast(ti.floor(fy), ti.i32), 0), ny - 2)
    tx = ti.min(ti.max(fx - i0, 0.0), 1.0)
    ty = ti.min(ti.max(fy - j0, 0.0), 1.0)
    return i0, j0, tx, ty


@ti.func
def splat_share(par: ti.template(), bc: ti.template(), b, i0, j0, tx, ty, c, nx, ny):
    """Corner c (0..3) of the splat cell: its node, bilinear weight and
    trapezoid area, and whether it takes a share (non-zero weight, not a
    Dirichlet node). Both field paths splat through this."""
    di = c // 2
    dj = c % 2
    wgt = (tx if di == 1 else 1.0 - tx) * (ty if dj == 1 else 1.0 - ty)
    ii = i0 + di
    jj = j0 + dj
    fixed, _ = fixed_value(par, bc, b, ii, jj, nx, ny)
    area = trapezoid_weight(ii, jj, nx, ny) * par[b].hx * par[b].hy
    return ii, jj, wgt, area, wgt != 0.0 and not fixed


@ti.func
def splat(rho: ti.template(), par: ti.template(), bc: ti.template(), b, q, x, y, amount):
    """Add `amount` of mass at (x, y) to rho[b, q]: bilinear shares / (w hx hy)."""
    real = rho.dtype
    nx = ti.static(rho.shape[2])
    ny = ti.static(rho.shape[3])
    hx = par[b].hx
    hy = par[b].hy
    i0, j0, tx, ty = splat_cell(hx, hy, x, y, nx, ny)
    for c in range(4):
        ii, jj, wgt, area, ok = splat_share(par, bc, b, i0, j0, tx, ty, c, nx, ny)
        if ok:
            rho[b, q, ii, jj] += ti.cast(amount * wgt / area, real)


MASS_LANES = 8  # partial sums of a row's mass (row_mass): one per node of a block of 8


@ti.func
def row_mass(f: ti.template(), b, p, r, edge) -> ti.f64:
    """sum_j w_j f[b, p, r, j] over one row, in f64: the row's share of the
    trapezoid mass (docs/model.md §1; hx*hy applied by the caller, edge the
    x-side rows i = 0 and nx-1, which weigh half).

    Every driver but the GPU's sums a row in this one order: node j = 1 + 8m
    + e into partial sum e, the 8 partial sums combined in a fixed tree, then
    the nodes left over one by one, then the two y-ends at weight 1/2. Eight
    independent sums let the core add them side by side: one running sum
    waits out the latency of every add, and held the parallel driver's row of
    a 4096^2 field at a third of memory speed. The order is fixed at compile
    time, so a row's mass is the same in a batch or alone, in any kernel that
    calls this: the stencil passes sum the rows they have just read, while
    they are in cache (f may be a flat row view, f[0, 0, row, j], as in
    stencil.py).
    """
    ny = ti.static(f.shape[3])
    L = ti.static(MASS_LANES)
    nb = ti.static((ny - 2) // L)
    # clamped, a row the compiler can prove inside f: it then loads a block
    # of 8 as one vector (2.4x faster at 4096^2; for r in range, a no-op)
    r = ti.min(ti.max(r, 0), ti.static(f.shape[0] * f.shape[1] * f.shape[2] - 1))
    acc = ti.Vector([0.0 for _ in ti.static(range(L))], dt=ti.f64)
    for m in range(nb):
        acc += ti.Vector([ti.cast(f[b, p, r, 1 + m * L + e], ti.f64) for e in ti.static(range(L))])
    s = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]))
    for e in ti.static(range((ny - 2) % L)):
        s += ti.cast(f[b, p, r, 1 + nb * L + e], ti.f64)
    s += 0.5 * (ti.cast(f[b, p, r, 0], ti.f64) + ti.cast(f[b, p, r, ny - 1], ti.f64))
    if edge:
        s *= 0.5
    return s


@ti.func
def source_rate(src: ti.template(), flag: ti.template(), b, k, t):
    """A_k(t) [mass/s]: constant or exponential decay, inside [t_on, t_off)
    (no t_off: on from t_on)."""
    a = src[b, k].a0
    if flag[b, k].exp_profile:
        a *= fmath.exp(-src[b, k].decay * t)
    if t < src[b, k].t_on or (flag[b, k].ends and t >= src[b, k].t_off):
        a = ti.f64(0.0)
    return a
