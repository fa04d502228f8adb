"""The binning grid: its constants, small geometry helpers, and the robots
binned into cells (searched in rings around a cell)."""

import math

import taichi as ti

REG_SLOTS = 8  # list entries a sensor pass holds in registers; longer lists are read from memory
TILE_SLOTS = 16  # list entries per tile in its own slots; longer lists go to a shared part
SUP_SLOTS = 48  # entries of a cell's gathered list; longer ones make its tiles search the grid themselves
MIN_TILES = 1024  # enough tiles to share out, even for a few robots
TILE_BALANCE = 0.2
COMBINE_PARTS = 4  # bands of tiles combined in parallel; fixed, so that the sums do not depend on the machine
SENSORS_PER_TILE = 16  # fewer sensors per tile would make the lists cost more than they save
REL = 1e-9  # relative margin on every bound (f64 round-off is ~1e-16)
ABS = 1e-12  # absolute margin, in units of the largest coordinate
SQRT2 = 1.4142135623730951


def tile_split(n_sensors: int, n_robots: int) -> tuple[int, int]:
    """(sx, sy): each grid cell (about one per robot) is cut into sx x sy
    tiles. Smaller tiles have shorter lists (less work per sensor) but cost
    more to build: the sum of the two is least near TILE_BALANCE *
    sqrt(sensors * robots) tiles (measured here; shallow), with at least
    MIN_TILES tiles and SENSORS_PER_TILE sensors per tile."""
    g = max(n_robots, 1)
    target = TILE_BALANCE * math.sqrt(n_sensors * g)
    target = min(max(target, MIN_TILES), max(n_sensors // SENSORS_PER_TILE, 1))
    s = max(1, round(math.sqrt(target / g)))
    return s, s


# --- small geometry helpers ------------------------------------------------------

@ti.func
def _f(x):
    return ti.cast(x, ti.f64)


@ti.func
def index(x, origin, width, n):
    """Grid index of coordinate x, clamped to 0..n-1 before the cast (x may be
    far outside, or infinite)."""
    f = (x - origin) / width
    i = 0
    if f >= n - 1:
        i = n - 1
    elif f > 0.0:
        i = ti.cast(ti.floor(f), ti.i32)
    return i


@ti.func
def gap(p, lo, hi):
    return ti.max(ti.max(lo - p, p - hi), ti.f64(0.0))


@ti.func
def far(p, lo, hi):
    return ti.max(ti.abs(p - lo), ti.abs(p - hi))


@ti.func
def far2(px, py, ax, bx, ay, by):
    """Squared distance from (px, py) to the farthest point of the box."""
    fx = far(px, ax, bx)
    fy = far(py, ay, by)
    return fx * fx + fy * fy


@ti.func
def padded(d, pad):
    """A distance bound widened past any round-off of the distances compared."""
    return d * (ti.f64(1.0) + ti.f64(REL)) + pad


@ti.func
def ring_len(w, h, k):
    """Cells of ring k around a w x h block of cells (ring 0 is the block)."""
    n = w * h
    if k > 0:
        n = 2 * (w + 2 * k) + 2 * (h + 2 * k - 2)
    return n


@ti.func
def _ring_cell(ilo, jlo, w, h, k, e):
    i = 0
    j = 0
    if k == 0:
        i = ilo + e % w
        j = jlo + e // w
    else:
        W = w + 2 * k
        H = h + 2 * k
        if e < W:
            i = ilo - k + e
            j = jlo - k
        elif e < 2 * W:
            i = ilo - k + e - W
            j = jlo + h - 1 + k
        elif e < 2 * W + H - 2:
            i = ilo - k
            j = jlo - k + 1 + e - 2 * W
        else:
            i = ilo + w - 1 + k
            j = jlo - k + 1 + e - 2 * W - (H - 2)
    return i, j


@ti.func
def ring_robots(bn: ti.template(), b, ilo, jlo, w, h, k, e):
    """Where the robots binned in cell e of ring k sit in member b's rlist:
    the range [lo, hi), empty for a cell off the grid."""
    i, j = _ring_cell(ilo, jlo, w, h, k, e)
    lo = 0
    hi = 0
    if i >= 0 and i < bn.grid[0].cells_x and j >= 0 and j < bn.grid[0].cells_y:
        c = j * bn.grid[0].cells_x + i
        lo = bn.rstart[b, c]
        hi = bn.rstart[b, c + 1]
    return lo, hi


# --- the grid ------------------------------------------------------------------------
GEOMETRY = ("x0", "y0",  # the grid's lower-left corner [length]
            "cell_wx", "cell_wy",  # a cell's width and height [length]
            "tile_wx", "tile_wy",  # a tile's width and height [length]
            "scale")  # the largest coordinate's magnitude, the unit of ABS [length]
GRID = ("cells_x", "cells_y",  # cells along x and y
        "split_x", "split_y",  # tiles per cell along x and y
        "tiles_x", "tiles_y")  # tiles along x and y
# bn.geo[0] and bn.grid[0]: the GEOMETRY and GRID structs above

@ti.func
def ring_bound(bn: ti.template(), b, k):
    """Lower bound of the distance from a block of cells to anything binned
    in ring k >= 1 (k - 1 whole cells lie between them)."""
    cmin = ti.min(bn.geo[0].cell_wx, bn.geo[0].cell_wy)
    return ti.max(_f(k - 1) * cmin * (ti.f64(1.0) - ti.f64(REL)) - bn.pad[b], ti.f64(0.0))


@ti.func
def block_of(bn: ti.template(), b, ax, bx, ay, by):
    """The block of cells that the box [ax, bx] x [ay, by] overlaps (clamped
    to the grid), and the last ring that still meets the grid."""
    gnx = bn.grid[0].cells_x
    gny = bn.grid[0].cells_y
    ilo = index(ax, bn.geo[0].x0, bn.geo[0].cell_wx, gnx)
    ihi = index(bx, bn.geo[0].x0, bn.geo[0].cell_wx, gnx)
    jlo = index(ay, bn.geo[0].y0, bn.geo[0].cell_wy, gny)
    jhi = index(by, bn.geo[0].y0, bn.geo[0].cell_wy, gny)
    kmax = ti.max(ti.max(ilo, jlo), ti.max(gnx - 1 - ihi, gny - 1 - jhi))
    return ilo, jlo, ihi - ilo + 1, jhi - jlo + 1, kmax


@ti.func
def cell_box(bn: ti.template(), b, i, j):
    """Cell (i, j)'s box, widened past the round-off of binning."""
    cwx = bn.geo[0].cell_wx
    cwy = bn.geo[0].cell_wy
    e = ti.f64(REL) * ti.max(cwx, cwy) + bn.pad[b]
    x = bn.geo[0].x0 + _f(i) * cwx
    y = bn.geo[0].y0 + _f(j) * cwy
    return x - e, x + cwx + e, y - e, y + cwy + e


@ti.func
def tile_box(bn: ti.template(), b, t):
    """Tile t's box, widened past the round-off of locating a sensor."""
    twx = bn.geo[0].tile_wx
    twy = bn.geo[0].tile_wy
    e = ti.f64(REL) * ti.max(twx, twy) + bn.pad[b]
    x = bn.geo[0].x0 + _f(t % bn.grid[0].tiles_x) * twx
    y = bn.geo[0].y0 + _f(t // bn.grid[0].tiles_x) * twy
    return x - e, x + twx + e, y - e, y + twy + e


@ti.func
def tile_of(bn: ti.template(), q):
    ix = index(q[0], bn.geo[0].x0, bn.geo[0].tile_wx, bn.grid[0].tiles_x)
    iy = index(q[1], bn.geo[0].y0, bn.geo[0].tile_wy, bn.grid[0].tiles_y)
    return iy * bn.grid[0].tiles_x + ix


@ti.func
def parent(bn: ti.template(), t):
    return (t // bn.grid[0].tiles_x) // bn.grid[0].split_y * bn.grid[0].cells_x + (t % bn.grid[0].tiles_x) // bn.grid[0].split_x


@ti.func
def bin_robots(st: ti.template(), bn: ti.template(), b):
    """Counting sort of member b's robots into the grid; within a cell the
    robots keep index order. Also the member's round-off pad."""
    scale = bn.geo[0].scale
    for r in range(st.n_robots):
        scale = ti.max(scale, ti.max(ti.abs(st.pos[b, r, 0]), ti.abs(st.pos[b, r, 1])))
    bn.pad[b] = ti.f64(ABS) * scale
    gnx = bn.grid[0].cells_x
    nc = gnx * bn.grid[0].cells_y
    for c in range(nc):
        bn.rfill[b, c] = 0
    for r in range(st.n_robots):
        c = index(st.pos[b, r, 1], bn.geo[0].y0, bn.geo[0].cell_wy, bn.grid[0].cells_y) * gnx \
            + index(st.pos[b, r, 0], bn.geo[0].x0, bn.geo[0].cell_wx, gnx)
        bn.rcell[b, r] = c
        bn.rfill[b, c] = bn.rfill[b, c] + 1
    acc = 0
    for c in range(nc):
        bn.rstart[b, c] = acc
        acc += bn.rfill[b, c]
        bn.rfill[b, c] = bn.rstart[b, c]
    bn.rstart[b, nc] = acc
    for r in range(st.n_robots):
        c = bn.rcell[b, r]
        bn.rlist[b, bn.rfill[b, c]] = r
        bn.rfill[b, c] = bn.rfill[b, c] + 1
