"""The field update of the parallel (large-grid) driver, at memory speed.

``advance_field(st, p, t0, n_sub, dt_s)`` advances rho by ``n_sub`` substeps
of docs/model.md §2-4 from parity ``p`` at time ``t0``; afterwards the field is at
parity ``(p + n_sub) % 2``. Substep ``sub`` adds its sources at
``t0 + sub * dt_s``, exactly as a loop of ``engine.substep_parallel`` does,
and every substep applies the Dirichlet values and Robin ghost nodes.

Two ways to get there, both parallel over (member, rows) with a plain
inner loop over j and the edges split off:

- ``substep``: one substep per pass over memory (read rho[p], write
  rho[1-p]), rows two at a time; the sources are splatted after the rows,
  as in the plain path.
- temporal blocking (``advance_blocked``; the default for n_sub > 1 on a
  CPU): one pass fuses up to ``K_MAX`` substeps. The rows are cut into
  strips; a strip of H rows reads H + 2k rows of the field once and sweeps
  them as a skewed wavefront: at step m it brings rows 2m, 2m+1 into a ring
  (level 0) and computes rows 2(m-s), 2(m-s)+1 of level s from rows
  2(m-s)-1 .. 2(m-s)+2 of level s-1 (halo rows are recomputed by both
  neighbours). Each level keeps 6 rows, so the k levels stay in the core's
  caches and the field is read and written once per k substeps. The splats
  of level s are added to each row as soon as it is computed, from a table
  sorted by (row, substep) that keeps the plain path's order of additions.

Rows are addressed through a flat (rows, ny) view: node (b, p, i, j) of
the dense row-major (B, 2, nx, ny) field is row (b*2 + p)*nx + i of
``rho[0, 0, :, :]``. The SLP vectoriser, which turns the unrolled blocks of
the j loop into vector code, must prove a block's addresses consecutive;
with two run-time indices (member, parity) before i it cannot (the i32
index arithmetic might wrap) and leaves the block scalar, 2x slower. The
view indexes past axis 2, which Taichi checks only with
``check_out_of_bound`` (``ti.init(debug=True)``); there ``advance_field``
falls back to the plain path.
"""

import math
import weakref

import taichi as ti

from . import diffusion, engine
from .fields import SCRATCH, Spec
from .runtime import cache, taichi_config


W = 8  # nodes per vector block of the inner loop (one AVX2 register of f32)
K_MAX = 16  # most substeps fused in one pass; sizes the ring buffers
RING = 6  # rows per level in the ring: a pair is computed from the 4 rows around it
MIN_BLOCK_NODES = 1 << 20  # below this the field lives in cache: blocking has nothing to save


# --- one row, or two ------------------------------------------------------------

@ti.func
def _clamp(x, lo, hi):
    return ti.min(ti.max(x, lo), hi)


@ti.func
def flat_row(nx, b, p, i):
    return (b * 2 + p) * nx + i


@ti.func
def neighbours(i, nx):
    """Rows i-1 and i+1, with the inner row standing in at the ends (ghost nodes)."""
    return (i - 1 if i > 0 else 1), (i + 1 if i < nx - 1 else nx - 2)


@ti.func
def n_rows(f: ti.template()):
    return ti.static(f.shape[0] * f.shape[1] * f.shape[2])


@ti.func
def coefficients(par: ti.template(), b, real: ti.template()):
    """cx = k dt_s / hx^2 and cy = k dt_s / hy^2 in the field's precision."""
    k = par[b].k
    dt_s = par[b].dt_s
    hx = par[b].hx
    hy = par[b].hy
    return ti.cast(k * dt_s / (hx * hx), real), ti.cast(k * dt_s / (hy * hy), real)


@ti.func
def opaque_zero(bc: ti.template(), b):
    """0, computed from a run-time table (bc's dirichlet holds 0/1 flags: min(flag, 0) = 0).

    Added to a row index it keeps the three reads of a centre row (j-1, j,
    j+1) apart: the compiler, which cannot prove them equal, loads three
    vectors instead of one vector and two lane-crossing shuffles (measured
    about 15 % faster in L1, one core).
    """
    return ti.cast(ti.min(bc[b, 0, 0].dirichlet, 0.0), ti.i32)


@ti.func
def interior(src: ti.template(), rm, rc, rp, dst: ti.template(), ro, cx, cy, zero):
    """Nodes j = 1 .. ny-2 of an interior row (no ghost terms).

    Blocks of W nodes (5 vector loads, FMAs, a vector store) that LLVM's SLP
    vectoriser builds from the unrolled block. The remainder is unrolled at
    compile time: a run-time remainder loop after the blocks makes LLVM leave
    the block loop scalar.
    """
    ny = ti.static(dst.shape[3])
    nb = ti.static((ny - 2) // W)
    rl = _clamp(rc + zero, 0, n_rows(src) - 1)
    rr = _clamp(rc - zero, 0, n_rows(src) - 1)
    for jb in range(nb):
        l = ti.Vector([src[0, 0, rl, jb * W + e] for e in ti.static(range(W))])
        c = ti.Vector([src[0, 0, rc, jb * W + 1 + e] for e in ti.static(range(W))])
        r = ti.Vector([src[0, 0, rr, jb * W + 2 + e] for e in ti.static(range(W))])
        u = ti.Vector([src[0, 0, rm, jb * W + 1 + e] for e in ti.static(range(W))])
        d = ti.Vector([src[0, 0, rp, jb * W + 1 + e] for e in ti.static(range(W))])
        for e in ti.static(range(W)):
            dst[0, 0, ro, jb * W + 1 + e] = diffusion.interior_node(c[e], u[e], d[e], l[e], r[e], cx, cy)
    for e in ti.static(range((ny - 2) % W)):
        j = 1 + nb * W + e
        c = src[0, 0, rc, j]
        dst[0, 0, ro, j] = diffusion.interior_node(c, src[0, 0, rm, j], src[0, 0, rp, j], src[0, 0, rc, j - 1],
                                                   src[0, 0, rc, j + 1], cx, cy)


@ti.func
def interior_pair(src: ti.template(), ra, rb, rc, rd, dst: ti.template(), ob, oc, cx, cy, zero):
    """Two interior rows at once: dst row ob from src rows ra, rb, rc and dst
    row oc from rb, rc, rd. 8 vector loads for 2 output vectors instead of
    10 (rb and rc each serve both rows): 1.6x the single-row rate when the
    rows come from L2 (the loads are the bottleneck of this stencil)."""
    ny = ti.static(dst.shape[3])
    nb = ti.static((ny - 2) // W)
    rbl = _clamp(rb + zero, 0, n_rows(src) - 1)
    rbr = _clamp(rb - zero, 0, n_rows(src) - 1)
    rcl = _clamp(rc + zero, 0, n_rows(src) - 1)
    rcr = _clamp(rc - zero, 0, n_rows(src) - 1)
    for jb in range(nb):
        a = ti.Vector([src[0, 0, ra, jb * W + 1 + e] for e in ti.static(range(W))])
        bl = ti.Vector([src[0, 0, rbl, jb * W + e] for e in ti.static(range(W))])
        bc = ti.Vector([src[0, 0, rb, jb * W + 1 + e] for e in ti.static(range(W))])
        br = ti.Vector([src[0, 0, rbr, jb * W + 2 + e] for e in ti.static(range(W))])
        cl = ti.Vector([src[0, 0, rcl, jb * W + e] for e in ti.static(range(W))])
        cc = ti.Vector([src[0, 0, rc, jb * W + 1 + e] for e in ti.static(range(W))])
        cr = ti.Vector([src[0, 0, rcr, jb * W + 2 + e] for e in ti.static(range(W))])
        d = ti.Vector([src[0, 0, rd, jb * W + 1 + e] for e in ti.static(range(W))])
        for e in ti.static(range(W)):
            dst[0, 0, ob, jb * W + 1 + e] = diffusion.interior_node(bc[e], a[e], cc[e], bl[e], br[e], cx, cy)
        for e in ti.static(range(W)):
            dst[0, 0, oc, jb * W + 1 + e] = diffusion.interior_node(cc[e], bc[e], d[e], cl[e], cr[e], cx, cy)
    for e in ti.static(range((ny - 2) % W)):
        j = 1 + nb * W + e
        b = src[0, 0, rb, j]
        c = src[0, 0, rc, j]
        dst[0, 0, ob, j] = diffusion.interior_node(b, src[0, 0, ra, j], c, src[0, 0, rb, j - 1], src[0, 0, rb, j + 1],
                                                   cx, cy)
        dst[0, 0, oc, j] = diffusion.interior_node(c, b, src[0, 0, rd, j], src[0, 0, rc, j - 1], src[0, 0, rc, j + 1],
                                                   cx, cy)


@ti.func
def y_ends(src: ti.template(), rm, rc, rp, dst: ti.template(), ro, par: ti.template(), bc: ti.template(), b,
           cx, cy, i, nx):
    """Nodes j = 0 and ny-1 of row i: :func:`diffusion.y_end_node` (the
    boundary rule shared with the small-grid path)."""
    real = dst.dtype
    ny = ti.static(dst.shape[3])
    for e in ti.static(range(2)):
        j = 0 if e == 0 else ny - 1
        jn = 1 if e == 0 else ny - 2
        dst[0, 0, ro, j] = diffusion.y_end_node(par, bc, b, e, src[0, 0, rc, j], src[0, 0, rm, j], src[0, 0, rp, j],
                                                src[0, 0, rc, jn], cx, cy, i, nx, ny, real)


@ti.func
def update_row(src: ti.template(), rm, rc, rp, dst: ti.template(), ro, par: ti.template(), bc: ti.template(),
               b, i, nx):
    """Row i of one substep: dst row ro from src rows rm, rc, rp (i-1, i, i+1).

    src, dst: (*, *, rows, ny) fields read through their flat row index; at
    i = 0 (nx-1) the caller passes row 1 (nx-2) for the missing neighbour,
    which the Robin ghost node reuses. Same arithmetic as
    :func:`diffusion.diffuse_row`; interior rows have no ghost terms and take
    the vectorised loop, the x sides read their condition node by node
    (diffusion.x_side_node).
    """
    real = dst.dtype
    ny = ti.static(dst.shape[3])
    rm = _clamp(rm, 0, n_rows(src) - 1)
    rc = _clamp(rc, 0, n_rows(src) - 1)
    rp = _clamp(rp, 0, n_rows(src) - 1)
    ro = _clamp(ro, 0, n_rows(dst) - 1)
    cx, cy = coefficients(par, b, real)
    if i == 0 or i == nx - 1:
        for j in range(1, ny - 1):
            dst[0, 0, ro, j] = diffusion.x_side_node(par, bc, b, i, j, nx, src[0, 0, rc, j], src[0, 0, rm, j],
                                                     src[0, 0, rp, j], src[0, 0, rc, j - 1], src[0, 0, rc, j + 1],
                                                     cx, cy, real)
    else:
        interior(src, rm, rc, rp, dst, ro, cx, cy, opaque_zero(bc, b))
    y_ends(src, rm, rc, rp, dst, ro, par, bc, b, cx, cy, i, nx)


@ti.func
def update_pair(src: ti.template(), ra, rb, rc, rd, dst: ti.template(), ob, oc, par: ti.template(),
                bc: ti.template(), b, i, nx):
    """Two interior rows i, i+1 (1 <= i, i+1 <= nx-2): dst rows ob, oc from
    src rows ra..rd (i-1 .. i+2); what update_row does for each."""
    real = dst.dtype
    ra = _clamp(ra, 0, n_rows(src) - 1)
    rb = _clamp(rb, 0, n_rows(src) - 1)
    rc = _clamp(rc, 0, n_rows(src) - 1)
    rd = _clamp(rd, 0, n_rows(src) - 1)
    ob = _clamp(ob, 0, n_rows(dst) - 1)
    oc = _clamp(oc, 0, n_rows(dst) - 1)
    cx, cy = coefficients(par, b, real)
    interior_pair(src, ra, rb, rc, rd, dst, ob, oc, cx, cy, opaque_zero(bc, b))
    y_ends(src, ra, rb, rc, dst, ob, par, bc, b, cx, cy, i, nx)
    y_ends(src, rb, rc, rd, dst, oc, par, bc, b, cx, cy, i + 1, nx)


@ti.func
def copy_row(src: ti.template(), rs, dst: ti.template(), rd):
    ny = ti.static(dst.shape[3])
    rs = _clamp(rs, 0, n_rows(src) - 1)
    rd = _clamp(rd, 0, n_rows(dst) - 1)
    # a plain loop here reloads the root pointer after every store (LLVM cannot
    # tell the store from the runtime struct) and stays scalar; 2W loads, then
    # 2W stores, let the SLP vectoriser merge them (remainder unrolled, as
    # above). Blocks of 2W ran as fast as blocks of W or up to 15 % faster
    # (4096^2, one thread); 4W no faster.
    nw = ti.static(2 * W)
    nb = ti.static(ny // nw)
    for jb in range(nb):
        v = ti.Vector([src[0, 0, rs, jb * nw + e] for e in ti.static(range(nw))])
        for e in ti.static(range(nw)):
            dst[0, 0, rd, jb * nw + e] = v[e]
    for e in ti.static(range(ny % nw)):
        dst[0, 0, rd, nb * nw + e] = src[0, 0, rs, nb * nw + e]


@ti.func
def is_inner_pair(i, nx):
    return 1 <= i and i + 1 <= nx - 2


# --- one substep per pass --------------------------------------------------------

@ti.kernel
def substep(st: ti.template(), p: ti.i32, t: ti.f64, mass: ti.i32):
    """rho[:, p] -> rho[:, 1-p]: one substep of docs/model.md §2-4, sources at time t.

    Parallel over (member, pair of rows). The same result as
    ``engine.substep_parallel`` up to the order in which fast math
    associates a + b - 2c. With mass = 1, each row's share of the mass of
    rho[:, p] into st.mass_row, summed right after the row is used, while
    it is in cache (no second pass over memory).
    """
    nx = ti.static(st.nx)
    for b, q in ti.ndrange(st.B, (nx + 1) // 2):
        i = 2 * q
        for r in range(i, ti.min(i + 2, nx)):  # the ledger's boundary inflow (diffusion.row_inflow)
            st.flux_row[b, r] = st.flux_row[b, r] + diffusion.row_inflow(st.rho, False, b, p, 0, st.par, st.bc, r, nx)
        if is_inner_pair(i, nx):
            update_pair(st.rho, flat_row(nx, b, p, i - 1), flat_row(nx, b, p, i), flat_row(nx, b, p, i + 1),
                        flat_row(nx, b, p, i + 2), st.rho, flat_row(nx, b, 1 - p, i), flat_row(nx, b, 1 - p, i + 1),
                        st.par, st.bc, b, i, nx)
        else:
            for r in range(i, ti.min(i + 2, nx)):
                rm, rp = neighbours(r, nx)
                update_row(st.rho, flat_row(nx, b, p, rm), flat_row(nx, b, p, r), flat_row(nx, b, p, rp),
                           st.rho, flat_row(nx, b, 1 - p, r), st.par, st.bc, b, r, nx)
        if mass:
            for r in range(i, ti.min(i + 2, nx)):
                st.mass_row[b, r] = diffusion.row_mass(st.rho, 0, 0, flat_row(nx, b, p, r), r == 0 or r == nx - 1)
    # a few nodes per source: a serial loop saves waking the thread pool
    ti.loop_config(serialize=True)
    for b in range(st.B):
        engine.add_sources(st, b, 1 - p, t)


@ti.kernel
def copy_field(st: ti.template(), p: ti.i32):
    """rho[:, 1-p] = rho[:, p], row by row: the STREAM-like bound of one pass."""
    nx = ti.static(st.nx)
    for b, i in ti.ndrange(st.B, nx):
        copy_row(st.rho, flat_row(nx, b, p, i), st.rho, flat_row(nx, b, 1 - p, i))


# --- temporal blocking -------------------------------------------------------------

class Blocking:
    """Scratch of the fused passes for one State (rings, halos, splat table).

    strip: rows per strip; n_strips per member; ring[0, 0, (t*K_MAX + s)*RING
    + i % RING, j] holds row i of level s of strip t; halo rows keep the
    2*K_MAX rows next to a strip that its neighbours overwrite in an
    in-place pass.
    """

    def __init__(self, st, strip_rows: int):
        sh = st.shape
        self.nx = sh.nx
        self.strip = strip_rows
        self.n_strips = math.ceil(sh.nx / self.strip)
        self.n_tasks = sh.B * self.n_strips
        self.max_entries = K_MAX * 4 * max(sh.n_sources + sh.n_robots, 1)
        self.n_keys = sh.nx * K_MAX
        types = {"real": st.rho.dtype, "i32": ti.i32}
        for name, sp in self.specs(sh, strip_rows).items():
            setattr(self, name, ti.field(types[sp.dtype], shape=sp.shape))

    @staticmethod
    def specs(sh, strip_rows: int) -> dict[str, Spec]:
        """The rings and halos of the strips, and the splat table (what the
        budget's "blocking rings" part counts)."""
        n_tasks = sh.B * math.ceil(sh.nx / strip_rows)
        entries = (sh.B, K_MAX * 4 * max(sh.n_sources + sh.n_robots, 1))
        return {
            "ring": Spec("real", (1, 1, n_tasks * K_MAX * RING, sh.ny), SCRATCH),
            "halo": Spec("real", (1, 1, n_tasks * 2 * K_MAX, sh.ny), SCRATCH),
            "e_key": Spec("i32", entries, SCRATCH), "e_col": Spec("i32", entries, SCRATCH),
            "e_val": Spec("real", entries, SCRATCH), "s_col": Spec("i32", entries, SCRATCH),
            "s_val": Spec("real", entries, SCRATCH),
            # after the sort, the entries of key (row*K_MAX + s) are
            # s_*[key_start[b, key + 1] : key_start[b, key + 2]]
            "key_start": Spec("i32", (sh.B, sh.nx * K_MAX + 2), SCRATCH),
            "n_entries": Spec("i32", (sh.B,), SCRATCH),
        }


@ti.func
def push_splat(st: ti.template(), bl: ti.template(), b, s, x, y, amount):
    """The table entries of ``diffusion.splat`` at level s (same values, same order)."""
    real = st.rho.dtype
    nx = ti.static(st.nx)
    ny = ti.static(st.ny)
    hx = st.par[b].hx
    hy = st.par[b].hy
    i0, j0, tx, ty = diffusion.splat_cell(hx, hy, x, y, nx, ny)
    for c in range(4):
        ii, jj, wgt, area, ok = diffusion.splat_share(st.par, st.bc, b, i0, j0, tx, ty, c, nx, ny)
        if ok:
            e = bl.n_entries[b]
            key = ii * K_MAX + s
            bl.e_key[b, e] = key
            bl.e_col[b, e] = jj
            bl.e_val[b, e] = ti.cast(amount * wgt / area, real)
            bl.key_start[b, key + 1] += 1
            bl.n_entries[b] = e + 1


@ti.func
def build_splats(st: ti.template(), bl: ti.template(), b, k, times: ti.template()):
    """Sources and actuators of the k substeps of a pass, sorted by (row, substep)."""
    for key in range(bl.n_keys + 2):
        bl.key_start[b, key] = 0
    bl.n_entries[b] = 0
    dt_s = st.par[b].dt_s
    for s in range(k):
        for q in range(st.n_sources + st.n_robots):
            a, x, y = engine.point_source(st, b, q, times[s])
            if a != 0.0:
                push_splat(st, bl, b, s, x, y, a * dt_s)
    # counted at key + 1, after the prefix sum key_start[key + 1] is the end of
    # key; the backward scatter moves it to the start of key and keeps the
    # order of entries with equal keys (the plain path's order of additions)
    for key in range(bl.n_keys + 1):
        bl.key_start[b, key + 1] += bl.key_start[b, key]
    n = bl.n_entries[b]
    for m in range(n):
        e = n - 1 - m
        key = bl.e_key[b, e]
        pos = bl.key_start[b, key + 1] - 1
        bl.key_start[b, key + 1] = pos
        bl.s_col[b, pos] = bl.e_col[b, e]
        bl.s_val[b, pos] = bl.e_val[b, e]


@ti.func
def add_splats(bl: ti.template(), dst: ti.template(), row, b, i, s):
    key = i * K_MAX + s
    for e in range(bl.key_start[b, key + 1], bl.key_start[b, key + 2]):
        dst[0, 0, row, bl.s_col[b, e]] += bl.s_val[b, e]


@ti.func
def ring_row(t, s, i):
    return (t * K_MAX + s) * RING + i % RING


@ti.func
def sweep_strip(st: ti.template(), bl: ti.template(), t, src, dst, k, in_place, mass):
    """Strip t of a fused pass: the skewed wavefront over its rows and halos."""
    nx = ti.static(st.nx)
    H = ti.static(bl.strip)
    NS = ti.static(bl.n_strips)
    b = t // NS
    r0 = (t % NS) * H
    r1 = ti.min(nx, r0 + H)
    lo0 = ti.max(0, r0 - k)
    hi0 = ti.min(nx, r1 + k)
    # step m: level s computes the pair of rows 2(m - s), 2(m - s) + 1
    # from rows 2(m - s) - 1 .. 2(m - s) + 2 of level s - 1, the last two
    # of which level s - 1 computed earlier in the same step
    for m in range(lo0 // 2, (hi0 + 1) // 2 + k):
        for s in range(k + 1):
            i = 2 * (m - s)
            lo = ti.max(0, r0 - (k - s))
            hi = ti.min(nx, r1 + (k - s))
            if s > 0:  # the ledger's boundary inflow of substep s-1, for the strip's own rows only
                for r in range(ti.max(i, r0), ti.min(i + 2, r1)):
                    st.flux_row[b, r] = st.flux_row[b, r] + diffusion.row_inflow(
                        bl.ring, True, b, 0, ring_row(t, s - 1, r), st.par, st.bc, r, nx)
            if s == 0:
                for r in range(ti.max(i, lo), ti.min(i + 2, hi)):
                    if in_place and r < r0:
                        copy_row(bl.halo, t * 2 * K_MAX + r - (r0 - k), bl.ring, ring_row(t, 0, r))
                    elif in_place and r >= r1:
                        copy_row(bl.halo, t * 2 * K_MAX + K_MAX + r - r1, bl.ring, ring_row(t, 0, r))
                    else:
                        copy_row(st.rho, flat_row(nx, b, src, r), bl.ring, ring_row(t, 0, r))
                    if mass and r0 <= r < r1:  # the strip's own rows of rho(src), from the ring
                        st.mass_row[b, r] = diffusion.row_mass(bl.ring, 0, 0, ring_row(t, 0, r),
                                                               r == 0 or r == nx - 1)
            elif lo <= i and i + 2 <= hi and is_inner_pair(i, nx):
                ra = ring_row(t, s - 1, i - 1)
                rb = ring_row(t, s - 1, i)
                rc = ring_row(t, s - 1, i + 1)
                rd = ring_row(t, s - 1, i + 2)
                if s == k:
                    ob = flat_row(nx, b, dst, i)
                    update_pair(bl.ring, ra, rb, rc, rd, st.rho, ob, ob + 1, st.par, st.bc, b, i, nx)
                    add_splats(bl, st.rho, ob, b, i, s - 1)
                    add_splats(bl, st.rho, ob + 1, b, i + 1, s - 1)
                else:
                    ob = ring_row(t, s, i)
                    oc = ring_row(t, s, i + 1)
                    update_pair(bl.ring, ra, rb, rc, rd, bl.ring, ob, oc, st.par, st.bc, b, i, nx)
                    add_splats(bl, bl.ring, ob, b, i, s - 1)
                    add_splats(bl, bl.ring, oc, b, i + 1, s - 1)
            else:
                # a pair cut by the strip's valid range or holding an edge row
                for r in range(ti.max(i, lo), ti.min(i + 2, hi)):
                    im, ip = neighbours(r, nx)
                    rm = ring_row(t, s - 1, im)
                    rc = ring_row(t, s - 1, r)
                    rp = ring_row(t, s - 1, ip)
                    if s == k:
                        out = flat_row(nx, b, dst, r)
                        update_row(bl.ring, rm, rc, rp, st.rho, out, st.par, st.bc, b, r, nx)
                        add_splats(bl, st.rho, out, b, r, s - 1)
                    else:
                        out = ring_row(t, s, r)
                        update_row(bl.ring, rm, rc, rp, bl.ring, out, st.par, st.bc, b, r, nx)
                        add_splats(bl, bl.ring, out, b, r, s - 1)


@ti.kernel
def fused_pass(st: ti.template(), bl: ti.template(), src: ti.i32, dst: ti.i32, k: ti.i32,
               times: ti.types.vector(K_MAX, ti.f64), mass: ti.i32):
    """k substeps (1 <= k <= K_MAX) from rho[:, src] into rho[:, dst] in one pass.

    src == dst is allowed: each strip then reads the rows its neighbours
    write from the halo copies made first. times[s]: time of substep s.
    mass = 1: each row's share of the mass of rho[:, src] into st.mass_row,
    summed as the row enters the ring.
    """
    nx = ti.static(st.nx)
    H = ti.static(bl.strip)
    NS = ti.static(bl.n_strips)
    in_place = src == dst
    for t, h in ti.ndrange(bl.n_tasks, 2 * K_MAX):
        if in_place and h % K_MAX < k:
            b = t // NS
            r0 = (t % NS) * H
            r1 = ti.min(nx, r0 + H)
            r = r0 - k + h if h < K_MAX else r1 + h - K_MAX
            if 0 <= r < nx:
                copy_row(st.rho, flat_row(nx, b, src, r), bl.halo, t * 2 * K_MAX + h)
    ti.loop_config(serialize=True)
    for b in range(st.B):
        build_splats(st, bl, b, k, times)
    # Taichi's CPU backend runs a range-for of a few hundred iterations or
    # fewer on one thread (engine.SPREAD): each strip owns SPREAD iterations
    # of which the first works, so that the strips share out over the cores
    for it in range(bl.n_tasks * engine.SPREAD):
        if it % engine.SPREAD == 0:
            sweep_strip(st, bl, it // engine.SPREAD, src, dst, k, in_place, mass)


def _blockings() -> "weakref.WeakKeyDictionary":
    """State -> its Blocking scratch, for this Taichi runtime (runtime.cache)."""
    return cache("blocking", weakref.WeakKeyDictionary)


def default_strip_rows(nx: int, n_threads: int | None = None) -> int:
    """About 4 strips per thread (the pool balances them), but at least 8*K_MAX
    rows, so that recomputing 2k halo rows costs little. n_threads: Taichi's
    CPU threads (None: the running runtime's)."""
    n_threads = max(n_threads or taichi_config().cpu_max_num_threads, 1)
    return max(8 * K_MAX, math.ceil(nx / (4 * n_threads)))


def blocking_for(st, strip_rows: int | None = None) -> Blocking:
    """The scratch of st (made on first use; new fields compile the pass anew)."""
    rows = strip_rows or default_strip_rows(st.nx)
    if rows < 1:
        raise ValueError(f"strip_rows = {rows} must be >= 1")
    bl = _blockings().get(st)
    if bl is None or bl.strip != rows:
        bl = _blockings()[st] = Blocking(st, rows)
    return bl


def pass_sizes(n_sub: int, max_fused: int) -> list[int]:
    """n_sub split into ceil(n_sub / max_fused) nearly equal passes, largest first."""
    m = math.ceil(n_sub / max_fused)
    q, r = divmod(n_sub, m)
    return [q + 1] * r + [q] * (m - r)


def blocking_pays(st, n_sub: int) -> bool:
    """Fuse when there are substeps to fuse, the field is larger than a cache
    and the arch is a CPU (a strip's serial wavefront suits a core, not a GPU)."""
    arch = taichi_config().arch
    return n_sub > 1 and st.nx * st.ny >= MIN_BLOCK_NODES and arch in (ti.x64, ti.arm64)


def advance_blocked(st, p: int, t0: float, n_sub: int, dt_s: float, max_fused: int = K_MAX,
                    strip_rows: int | None = None, mass: bool = False) -> None:
    """n_sub substeps in passes of at most max_fused substeps each (mass:
    the first pass sums the rows' masses of the field it starts from).

    A pass writes either the other parity or, in place, its own; exactly one
    out-of-place pass when n_sub is odd leaves the field at (p + n_sub) % 2.
    Deeper passes ran faster at 4096^2 (two cores, f32: 3.5 G/s for 4
    substeps, 3.9 for 16; f64 1.8 for 16; stencil_bench.py) even where the
    ring outgrows L2: the loads from L2 or L3 cost about the same.
    """
    if not 1 <= max_fused <= K_MAX:
        raise ValueError(f"max_fused = {max_fused} must be in 1..{K_MAX}")
    bl = blocking_for(st, strip_rows)
    cur = p
    sub = 0
    flip = n_sub % 2 == 1
    sizes = pass_sizes(n_sub, max_fused)
    # an in-place pass needs k >= 1 only; the one flip goes to the smallest pass
    for n, k in enumerate(sizes):
        dst = 1 - cur if (flip and n == len(sizes) - 1) else cur
        times = [t0 + (sub + s) * dt_s if s < k else 0.0 for s in range(K_MAX)]
        fused_pass(st, bl, cur, dst, k, times, int(mass and n == 0))
        cur = dst
        sub += k


def advance_field(st, p: int, t0: float, n_sub: int, dt_s: float, max_fused: int | None = None,
                  strip_rows: int | None = None, fuse_substeps: int = 1, mass: bool = False) -> None:
    """Advance rho by n_sub substeps from parity p at time t0 (see the module doc).

    max_fused: substeps per pass; None takes fuse_substeps (the scenario's
    run.fuse_substeps; 1, one substep per pass) where blocking can pay
    (:func:`blocking_pays`).
    strip_rows: rows per strip of a fused pass (None: :func:`default_strip_rows`).
    mass: the first pass also writes each row's share of the mass of rho[:, p]
    into st.mass_row (diffusion.row_mass, the order every path shares).
    With Taichi's bounds checks on, the plain path (the flat row view would
    trip them).
    """
    if taichi_config().check_out_of_bound:
        for sub in range(n_sub):
            engine.substep_parallel(st, (p + sub) % 2, t0 + sub * dt_s, int(mass and sub == 0))
        return
    if max_fused is None:  # blocking only where it can pay at all
        max_fused = min(fuse_substeps, K_MAX) if fuse_substeps > 1 and blocking_pays(st, n_sub) else 1
    if max_fused > 1 and n_sub > 1:
        advance_blocked(st, p, t0, n_sub, dt_s, max_fused, strip_rows, mass)
        return
    for sub in range(n_sub):
        substep(st, (p + sub) % 2, t0 + sub * dt_s, int(mass and sub == 0))
