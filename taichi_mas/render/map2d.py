"""The top view and the overlays: field colours with the Voronoi boundaries,
discs and segments inked by an order-free atomic max, and the composite."""

import math

import taichi as ti

from .. import fmath
from .shading import BG, blend, lut_colour
from .view3d import line_alpha, pack, unpack

# --- the top view and the overlays ----------------------------------------------

@ti.kernel
def normalise_view(view: ti.template(), view_s: ti.template(), nvx: ti.i32, nvy: ti.i32, frame: ti.template()):
    """view_s = norm(view) per node, so the pixels interpolate s instead of taking a log each."""
    fp = frame[None]
    for a in range(nvx):
        for b in range(nvy):
            view_s[a, b] = ti.cast(fp.norm(ti.cast(view[a, b], ti.f64)), ti.f32)


@ti.func
def cell_edge_distance(rpos: ti.template(), n_robots, wx, wy):
    """(bounded, distance) from world (wx, wy) to the edge of its Voronoi cell.

    With i the nearest robot (ties to the lower index), the distance is the
    min over k != i of (|q-p_k|^2 - |q-p_i|^2) / (2 |p_k - p_i|), the distance
    to the bisector of i and k; bounded is False where every other robot sits
    on robot i (the cell has no edge).
    """
    best = 0
    bd = (wx - rpos[0, 0]) ** 2 + (wy - rpos[0, 1]) ** 2
    for r in range(1, n_robots):
        d2 = (wx - rpos[r, 0]) ** 2 + (wy - rpos[r, 1]) ** 2
        if d2 < bd:
            bd = d2
            best = r
    bx, by = rpos[best, 0], rpos[best, 1]
    bounded = False
    dmin = ti.f64(0.0)
    for r in range(n_robots):
        if r != best:
            ex = rpos[r, 0] - bx
            ey = rpos[r, 1] - by
            sep2 = ex * ex + ey * ey
            if sep2 > 1e-24:
                d2 = (wx - rpos[r, 0]) ** 2 + (wy - rpos[r, 1]) ** 2
                d = (d2 - bd) / (2.0 * ti.sqrt(sep2))
                if bounded:
                    dmin = ti.min(dmin, d)
                else:
                    dmin = d
                bounded = True
    return bounded, dmin


@ti.kernel
def shade_map(view_s: ti.template(), nvx: ti.i32, nvy: ti.i32, rpos: ti.template(), n_robots: ti.i32,
              lut: ti.template(), vor_ink: ti.types.vector(3, ti.f32), frame_ink: ti.types.vector(3, ti.f32),
              frame: ti.template(), img: ti.template(), x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32):
    """Top view: field colour at each pixel centre, Voronoi boundaries, the colour bar, frames.

    World (x, y) of pixel (px, py): x = (px + 1/2 - map_x0)/map_scale, y = Ly - (py + 1/2 - map_y0)/map_scale;
    colour = table(bilinear of the normalised node values view_s).
    Voronoi boundaries: lines at the distance of cell_edge_distance.
    """
    fp = frame[None]
    for py in range(y0, y1):
        ms = fp.map_scale
        Lx, Ly = fp.lx, fp.ly
        mx0 = fp.map_x0
        mw = Lx * ms
        mh = Ly * ms
        vor_hw = fp.voronoi_half_width
        cbx0, cbx1, cby0, cby1 = fp.colourbar_x0, fp.colourbar_x1, fp.colourbar_y0, fp.colourbar_y1
        gy = py + 0.5 - fp.map_y0
        wy = Ly - gy / ms
        row_in = 0 <= gy <= mh
        row_frame = -1.5 <= gy <= mh + 1.5
        fy = wy / Ly * (nvy - 1)
        j0 = ti.math.clamp(ti.cast(ti.floor(fy), ti.i32), 0, nvy - 2)
        ty_ = ti.math.clamp(fy - j0, 0.0, 1.0)
        qy = py + 0.5
        cb_row = cby0 <= qy <= cby1
        cb_frame_row = cby0 - 1.5 <= qy <= cby1 + 1.5
        cb_s = 1.0 - 2.0 * (qy - cby0) / (cby1 - cby0)
        for px in range(x0, x1):
            c = ti.Vector([BG[0], BG[1], BG[2]], dt=ti.f32)
            gx = px + 0.5 - mx0
            if row_in and 0 <= gx <= mw:
                wx = gx / ms
                fx = wx / Lx * (nvx - 1)
                i0 = ti.math.clamp(ti.cast(ti.floor(fx), ti.i32), 0, nvx - 2)
                tx_ = ti.math.clamp(fx - i0, 0.0, 1.0)
                sv = ((1 - tx_) * ((1 - ty_) * view_s[i0, j0] + ty_ * view_s[i0, j0 + 1])
                      + tx_ * ((1 - ty_) * view_s[i0 + 1, j0] + ty_ * view_s[i0 + 1, j0 + 1]))
                c = lut_colour(lut, sv)
                if n_robots >= 2:
                    bounded, dmin = cell_edge_distance(rpos, n_robots, wx, wy)
                    if bounded:
                        a = 0.85 * line_alpha(dmin * ms, vor_hw)
                        c = blend(c, vor_ink, ti.cast(a, ti.f32))
            elif row_frame and -1.5 <= gx <= mw + 1.5:
                c = frame_ink
            qx = px + 0.5
            if cb_row and cbx0 <= qx <= cbx1:
                c = lut_colour(lut, cb_s)
            elif cb_frame_row and cbx0 - 1.5 <= qx <= cbx1 + 1.5:
                c = frame_ink
            img[py, px] = pack(c)


@ti.func
def ink_key(layer, cov, colour):
    a = ti.cast(ti.floor(cov * 255.0 + 0.5), ti.i32)
    return (layer << 24) | (a << 16) | colour


@ti.func
def disc_box(cxp, cyp, ext, x0, x1, y0, y1):
    """The pixels within ext of (cxp, cyp) on both axes, clipped to the panel [x0, x1) x [y0, y1)."""
    qx0 = ti.max(x0, ti.cast(ti.floor(cxp - ext), ti.i32))
    qx1 = ti.min(x1 - 1, ti.cast(ti.ceil(cxp + ext), ti.i32))
    qy0 = ti.max(y0, ti.cast(ti.floor(cyp - ext), ti.i32))
    qy1 = ti.min(y1 - 1, ti.cast(ti.ceil(cyp + ext), ti.i32))
    return qx0, qx1, qy0, qy1


@ti.kernel
def ink_discs(discs: ti.template(), n: ti.i32, ink: ti.template(), frame: ti.template(),
              x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32):
    """Filled discs with an outline.

    discs[k] = (x, y [world], radius [px], outline width [px], fill colour, outline colour, layer).
    Coverage of the disc edge: clamp(R + 1/2 - d, 0, 1) (one-pixel antialiasing).
    """
    fp = frame[None]
    for k in range(n):
        cxp, cyp = fp.map_px(discs[k, 0], discs[k, 1])
        R = ti.cast(discs[k, 2], ti.f64)
        ow = ti.cast(discs[k, 3], ti.f64)
        fill = ti.cast(discs[k, 4], ti.i32)
        line = ti.cast(discs[k, 5], ti.i32)
        layer = ti.cast(discs[k, 6], ti.i32)
        qx0, qx1, qy0, qy1 = disc_box(cxp, cyp, R + ow + 1.0, x0, x1, y0, y1)
        for py in range(qy0, qy1 + 1):
            for px in range(qx0, qx1 + 1):
                dx = px + 0.5 - cxp
                dy = py + 0.5 - cyp
                d = ti.sqrt(dx * dx + dy * dy)
                cov = ti.math.clamp(R + 0.5 - d, 0.0, 1.0)
                colour = line
                if d < R - ow:
                    colour = fill
                if cov > 0.0:
                    ti.atomic_max(ink[py, px], ink_key(layer, cov, colour))


@ti.kernel
def ink_rings(rings: ti.template(), n: ti.i32, ink: ti.template(), frame: ti.template(),
              x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32):
    """Circles drawn as a line, solid or dashed.

    rings[k] = (x, y [world], radius [px], line width [px], colour, layer, dashes around: 0 for a solid line).
    """
    fp = frame[None]
    for k in range(n):
        cxp, cyp = fp.map_px(rings[k, 0], rings[k, 1])
        R = ti.cast(rings[k, 2], ti.f64)
        w = ti.cast(rings[k, 3], ti.f64)
        colour = ti.cast(rings[k, 4], ti.i32)
        layer = ti.cast(rings[k, 5], ti.i32)
        dashes = ti.cast(rings[k, 6], ti.i32)
        qx0, qx1, qy0, qy1 = disc_box(cxp, cyp, R + w + 1.0, x0, x1, y0, y1)
        for py in range(qy0, qy1 + 1):
            for px in range(qx0, qx1 + 1):
                dx = px + 0.5 - cxp
                dy = py + 0.5 - cyp
                d = ti.sqrt(dx * dx + dy * dy)
                cov = line_alpha(ti.abs(d - R), 0.5 * w)
                if dashes > 0:
                    ang = fmath.atan2(dy, dx) + math.pi
                    if ti.cast(ti.floor(ang / (2 * math.pi) * 2 * dashes), ti.i32) % 2 == 1:
                        cov = 0.0
                if cov > 0.0:
                    ti.atomic_max(ink[py, px], ink_key(layer, cov, colour))


@ti.kernel
def ink_segments(segs: ti.template(), n: ti.i32, ink: ti.template(), frame: ti.template(),
                 x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32):
    """Line segments with round caps: segs[k] = (x0, y0, x1, y1 [world], width [px], colour, layer, dash [px])."""
    fp = frame[None]
    for k in range(n):
        ax, ay = fp.map_px(segs[k, 0], segs[k, 1])
        bx, by = fp.map_px(segs[k, 2], segs[k, 3])
        hw = 0.5 * ti.cast(segs[k, 4], ti.f64)
        colour = ti.cast(segs[k, 5], ti.i32)
        layer = ti.cast(segs[k, 6], ti.i32)
        dash = ti.cast(segs[k, 7], ti.f64)
        ext = hw + 1.0
        qx0 = ti.max(x0, ti.cast(ti.floor(ti.min(ax, bx) - ext), ti.i32))
        qx1 = ti.min(x1 - 1, ti.cast(ti.ceil(ti.max(ax, bx) + ext), ti.i32))
        qy0 = ti.max(y0, ti.cast(ti.floor(ti.min(ay, by) - ext), ti.i32))
        qy1 = ti.min(y1 - 1, ti.cast(ti.ceil(ti.max(ay, by) + ext), ti.i32))
        ex = bx - ax
        ey = by - ay
        len2 = ex * ex + ey * ey
        for py in range(qy0, qy1 + 1):
            for px in range(qx0, qx1 + 1):
                qx = px + 0.5 - ax
                qy = py + 0.5 - ay
                t = ti.f64(0.0)
                if len2 > 1e-18:
                    t = ti.math.clamp((qx * ex + qy * ey) / len2, 0.0, 1.0)
                d = ti.sqrt((qx - t * ex) ** 2 + (qy - t * ey) ** 2)
                cov = line_alpha(d, hw)
                if dash > 0 and ti.cast(ti.floor(t * ti.sqrt(len2) / dash), ti.i32) % 2 == 1:
                    cov = 0.0
                if cov > 0.0:
                    ti.atomic_max(ink[py, px], ink_key(layer, cov, colour))


@ti.kernel
def composite(img: ti.template(), ink: ti.template(), pal: ti.template(), labels: ti.template(),
              W: ti.i32, H: ti.i32):
    """img = base colour, then the top overlay blended by its coverage, then the label layer
    (RGBA, straight alpha). Resets the overlay buffer behind itself."""
    for py in range(H):
        for px in range(W):
            key = ink[py, px]
            lab = labels[py, px]
            la = ti.cast(lab >> 24, ti.i32)
            if key > 0 or la > 0:
                c = unpack(img[py, px])
                if key > 0:
                    a = ((key >> 16) & 255) / 255.0
                    ci = key & 0xFFFF
                    c = blend(c, ti.Vector([pal[ci, 0], pal[ci, 1], pal[ci, 2]]), ti.cast(a, ti.f32))
                    ink[py, px] = 0
                if la > 0:
                    c = blend(c, unpack(lab), ti.cast(la / 255.0, ti.f32))
                img[py, px] = pack(c)
