"""Offscreen frames drawn by Taichi kernels: a shaded height field and a top view.

A frame is ``width x height`` RGB: a header line of numbers, the 3D view of
rho(x, y, t) on the left (the paper's left panels) and the top view on the
right (field colours, sensors, Voronoi boundaries, robots with their trails,
obstacles with their influence circle, sources). No window, no OpenGL/Vulkan:
every pixel is computed by the kernels below, on any Taichi arch.

How a frame is made (one launch each, parallel over pixel rows or items):

1. ``resample_field`` / ``Renderer.upload``: the field on at most
   ``render.max_view`` nodes a side (bilinear), so a big grid costs what a
   small one does; ``normalise_view`` maps it through the run's fixed norm.
2. 3D view, a software rasteriser with a visibility buffer:
   ``mesh_nodes`` and ``mesh_normals`` project the height-field mesh
   (orthographic, MATLAB's default view az = -37.5, el = 30 degrees);
   ``raster_mesh`` keeps, per pixel, the smallest key ``depth << 32 | triangle``
   by an atomic min, so the result does not depend on thread order;
   ``shade_view3d`` shades each covered pixel from its triangle (Lambert light,
   interpolated normals, mesh lines) and copies the backdrop elsewhere
   (``draw_backdrop``: floor and back walls, ray-cast once per layout).
3. Top view: ``shade_map`` colours each pixel from the field and draws the
   Voronoi boundaries as the exact distance to the bisector of the nearest
   robot and each other robot.
4. Overlays: ``ink_discs`` and ``ink_segments`` keep, per pixel, the atomic
   max of ``layer << 24 | coverage << 16 | colour`` (again order-free);
   ``composite`` blends the winner and the cached label layer over the base.

Text that is the same in every frame is drawn once by :mod:`.text` (Pillow)
into the label layer; the header numbers and robot numbers are written on
each frame's image.

Everything here also runs on plain arrays (:func:`render_frame`), which is
how the figures and tests use it.
"""

import math
from dataclasses import dataclass, field

import numpy as np
import taichi as ti

from . import colormap as cm
from . import text as tx

# --- the parameter vector the kernels read (indices into Renderer.par) -------
(P_MX0, P_MY0, P_MS, P_LX, P_LY, P_VMAX, P_LINC, P_LOGK,
 P_RX, P_RY, P_RZ, P_UX, P_UY, P_UZ, P_FX, P_FY, P_FZ,
 P_S3, P_O3X, P_O3Y, P_CX, P_CY, P_ZH, P_DMIN, P_DMAX,
 P_LX3, P_LY3, P_LZ3, P_MESHLINES, P_WALLX, P_WALLY, P_GRID,
 P_CBX0, P_CBX1, P_CBY0, P_CBY1, P_VOR_HW, P_NZT, P_AMB, P_DIF) = range(40)
P_ZT = 40  # up to N_ZT z levels of the back walls' lines follow
N_ZT = 8
N_PAR = P_ZT + N_ZT

DEPTH_BITS = 30
ZMAX_SHIFT = 62  # "no triangle here" is 1 << 62, larger than any depth << 32 | id
BARY_EPS = 1e-7  # shared edges belong to both triangles; the depth key decides
MESH_MAX = 161  # most mesh nodes a side of the 3D view (finer adds nothing at panel size)
AMBIENT, DIFFUSE = 0.42, 0.58
BG = (1.0, 1.0, 1.0)
FLOOR_GREY, WALL_GREY, GRID_GREY, EDGE_GREY = 0.93, 0.965, 0.80, 0.55

# overlay layers (higher is drawn on top)
L_PATH, L_SENSOR, L_HALO, L_TRAIL, L_RING, L_OBSTACLE, L_SOURCE, L_ROBOT = 1, 2, 3, 4, 5, 6, 7, 8


# --- small functions shared by the kernels -------------------------------------

@ti.func
def norm_value(v, vmax, c, logk):
    """Concentration -> [-1, 1] (colormap.Norm): linear below c, logarithmic above."""
    s = ti.f64(0.0)  # the view parameters are f64 whatever the field precision
    if logk > 0:
        s = ti.math.sign(v) * ti.log(1.0 + ti.abs(v) / c) * logk
    else:
        s = v / vmax
    return ti.math.clamp(s, -1.0, 1.0)


@ti.func
def lut_colour(lut: ti.template(), s):
    n = ti.static(lut.shape[0])
    k = ti.cast(ti.floor((s + 1.0) * 0.5 * (n - 1) + 0.5), ti.i32)
    k = ti.math.clamp(k, 0, n - 1)
    return ti.Vector([lut[k, 0], lut[k, 1], lut[k, 2]], dt=ti.f32)


@ti.func
def sample(view: ti.template(), nvx, nvy, fx, fy):
    """Bilinear value at fractional node index (fx, fy) of the view."""
    i0 = ti.math.clamp(ti.cast(ti.floor(fx), ti.i32), 0, nvx - 2)
    j0 = ti.math.clamp(ti.cast(ti.floor(fy), ti.i32), 0, nvy - 2)
    tx_ = ti.math.clamp(fx - i0, 0.0, 1.0)
    ty_ = ti.math.clamp(fy - j0, 0.0, 1.0)
    v00 = ti.cast(view[i0, j0], ti.f64)
    v10 = ti.cast(view[i0 + 1, j0], ti.f64)
    v01 = ti.cast(view[i0, j0 + 1], ti.f64)
    v11 = ti.cast(view[i0 + 1, j0 + 1], ti.f64)
    return (1 - tx_) * ((1 - ty_) * v00 + ty_ * v01) + tx_ * ((1 - ty_) * v10 + ty_ * v11)


@ti.func
def edge_weights(ax, ay, bx, by, cx, cy, qx, qy):
    """Barycentric weights of q in triangle abc (screen space) and its signed double area."""
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    w0 = 0.0
    w1 = 0.0
    if ti.abs(area) > 1e-12:
        w0 = ((bx - qx) * (cy - qy) - (by - qy) * (cx - qx)) / area
        w1 = ((cx - qx) * (ay - qy) - (cy - qy) * (ax - qx)) / area
    return w0, w1, 1.0 - w0 - w1, area


@ti.func
def triangle_nodes(tri, my):
    """Mesh nodes (i, j) of triangle tri: cell (ci, cj), half 0 below the diagonal, 1 above."""
    cell = tri // 2
    half = tri % 2
    ci = cell // (my - 1)
    cj = cell % (my - 1)
    ia, ja = ci, cj
    ib, jb = ci + 1, cj
    ic, jc = ci + 1, cj + 1
    if half == 1:
        ib, jb = ci + 1, cj + 1
        ic, jc = ci, cj + 1
    return half, ia, ja, ib, jb, ic, jc


@ti.func
def blend(c, ink, a):
    return c + (ink - c) * a


# --- kernels --------------------------------------------------------------------

@ti.kernel
def resample_field(rho: ti.template(), b: ti.i32, p: ti.i32, nx: ti.i32, ny: ti.i32,
                   view: ti.template(), nvx: ti.i32, nvy: ti.i32):
    """view[a, c] = rho[b, p] bilinear at node (a (nx-1)/(nvx-1), c (ny-1)/(nvy-1)); exact when equal sizes."""
    for a in range(nvx):
        fx = a * (nx - 1.0) / (nvx - 1.0)
        i0 = ti.math.clamp(ti.cast(ti.floor(fx), ti.i32), 0, nx - 2)
        tx_ = fx - i0
        for c in range(nvy):
            fy = c * (ny - 1.0) / (nvy - 1.0)
            j0 = ti.math.clamp(ti.cast(ti.floor(fy), ti.i32), 0, ny - 2)
            ty_ = fy - j0
            v = ((1 - tx_) * ((1 - ty_) * rho[b, p, i0, j0] + ty_ * rho[b, p, i0, j0 + 1])
                 + tx_ * ((1 - ty_) * rho[b, p, i0 + 1, j0] + ty_ * rho[b, p, i0 + 1, j0 + 1]))
            view[a, c] = ti.cast(v, ti.f32)


@ti.kernel
def max_abs(view: ti.template(), nvx: ti.i32, nvy: ti.i32, out: ti.template()):
    """out[0] = max |view| (a max does not depend on the order of the atomics)."""
    out[0] = 0.0
    for a in range(nvx):
        m = ti.f64(0.0)
        for c in range(nvy):
            m = ti.max(m, ti.abs(ti.cast(view[a, c], ti.f64)))
        ti.atomic_max(out[0], m)


@ti.func
def pack(c):
    """RGB in 0..1 -> one u32, bytes R, G, B, 255 (a little-endian uint8 (..., 4) view is RGBA)."""
    r = ti.cast(ti.math.clamp(c[0] * 255.0 + 0.5, 0.0, 255.0), ti.u32)
    g = ti.cast(ti.math.clamp(c[1] * 255.0 + 0.5, 0.0, 255.0), ti.u32)
    b = ti.cast(ti.math.clamp(c[2] * 255.0 + 0.5, 0.0, 255.0), ti.u32)
    return r | (g << 8) | (b << 16) | (ti.cast(255, ti.u32) << 24)


@ti.func
def unpack(v):
    return ti.Vector([ti.cast(v & 255, ti.f32), ti.cast((v >> 8) & 255, ti.f32),
                      ti.cast((v >> 16) & 255, ti.f32)]) * ti.cast(1.0 / 255.0, ti.f32)


@ti.kernel
def mesh_nodes(view_s: ti.template(), nvx: ti.i32, nvy: ti.i32, mesh_h: ti.template(), mesh_s: ti.template(),
               mx: ti.i32, my: ti.i32, par: ti.template()):
    """Height h = norm(rho) of each mesh node (bilinear in the normalised view) and its
    screen position (x, y, depth).

    Orthographic camera: right r, up u, forward f (away from the viewer);
    world point P = (x - cx, y - cy, zh h); screen = O3 + S3 (P.r, -P.u); depth = P.f.
    """
    for i in range(mx):
        for j in range(my):
            fx = i * (nvx - 1.0) / (mx - 1.0)
            fy = j * (nvy - 1.0) / (my - 1.0)
            h = sample(view_s, nvx, nvy, fx, fy)
            x = i * par[P_LX] / (mx - 1.0) - par[P_CX]
            y = j * par[P_LY] / (my - 1.0) - par[P_CY]
            z = par[P_ZH] * h
            mesh_h[i, j] = ti.cast(h, ti.f32)
            mesh_s[i, j, 0] = ti.cast(par[P_O3X] + par[P_S3] * (x * par[P_RX] + y * par[P_RY] + z * par[P_RZ]),
                                      ti.f32)
            mesh_s[i, j, 1] = ti.cast(par[P_O3Y] - par[P_S3] * (x * par[P_UX] + y * par[P_UY] + z * par[P_UZ]),
                                      ti.f32)
            mesh_s[i, j, 2] = ti.cast(x * par[P_FX] + y * par[P_FY] + z * par[P_FZ], ti.f32)


@ti.kernel
def mesh_normals(mesh_h: ti.template(), mesh_n: ti.template(), mx: ti.i32, my: ti.i32, par: ti.template()):
    """Unit normals (-dz/dx, -dz/dy, 1)/|.| by central differences (one-sided at the edges)."""
    for i in range(mx):
        dx = par[P_LX] / (mx - 1.0)
        dy = par[P_LY] / (my - 1.0)
        for j in range(my):
            i0 = ti.max(i - 1, 0)
            i1 = ti.min(i + 1, mx - 1)
            j0 = ti.max(j - 1, 0)
            j1 = ti.min(j + 1, my - 1)
            zx = par[P_ZH] * (mesh_h[i1, j] - mesh_h[i0, j]) / ((i1 - i0) * dx)
            zy = par[P_ZH] * (mesh_h[i, j1] - mesh_h[i, j0]) / ((j1 - j0) * dy)
            n = ti.Vector([-zx, -zy, 1.0]).normalized()
            for k in ti.static(range(3)):
                mesh_n[i, j, k] = ti.cast(n[k], ti.f32)


@ti.kernel
def raster_mesh(mesh_s: ti.template(), mx: ti.i32, my: ti.i32, zkey: ti.template(), par: ti.template(),
                x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32):
    """Per pixel of the panel [x0, x1) x [y0, y1): atomic min of depth << 32 | triangle id."""
    for cell in range((mx - 1) * (my - 1)):
        for half in range(2):
            tri = 2 * cell + half
            _, ia, ja, ib, jb, ic, jc = triangle_nodes(tri, my)
            ax, ay, ad = mesh_s[ia, ja, 0], mesh_s[ia, ja, 1], mesh_s[ia, ja, 2]
            bx, by, bd = mesh_s[ib, jb, 0], mesh_s[ib, jb, 1], mesh_s[ib, jb, 2]
            cx, cy, cd = mesh_s[ic, jc, 0], mesh_s[ic, jc, 1], mesh_s[ic, jc, 2]
            qx0 = ti.max(x0, ti.cast(ti.floor(ti.min(ax, bx, cx)), ti.i32))
            qx1 = ti.min(x1 - 1, ti.cast(ti.ceil(ti.max(ax, bx, cx)), ti.i32))
            qy0 = ti.max(y0, ti.cast(ti.floor(ti.min(ay, by, cy)), ti.i32))
            qy1 = ti.min(y1 - 1, ti.cast(ti.ceil(ti.max(ay, by, cy)), ti.i32))
            dmin = par[P_DMIN]
            dspan = par[P_DMAX] - par[P_DMIN]
            for py in range(qy0, qy1 + 1):
                for px in range(qx0, qx1 + 1):
                    w0, w1, w2, area = edge_weights(ax, ay, bx, by, cx, cy, px + 0.5, py + 0.5)
                    if ti.abs(area) > 1e-12 and w0 >= -BARY_EPS and w1 >= -BARY_EPS and w2 >= -BARY_EPS:
                        d = w0 * ad + w1 * bd + w2 * cd
                        dq = ti.math.clamp((d - dmin) / dspan, 0.0, 1.0) * (1 << DEPTH_BITS)
                        key = (ti.cast(dq, ti.i64) << 32) | ti.cast(tri, ti.i64)
                        ti.atomic_min(zkey[py, px], key)


@ti.func
def line_alpha(dist_px, half_width):
    return ti.math.clamp(half_width + 0.5 - dist_px, 0.0, 1.0)


@ti.func
def grid_line_dist(w, spacing):
    """Distance (world) from coordinate w to the nearest multiple of spacing."""
    k = ti.floor(w / spacing + 0.5)
    return ti.abs(w - k * spacing)


@ti.kernel
def draw_backdrop(par: ti.template(), backdrop: ti.template(), x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32):
    """The 3D panel without the surface: floor z = -zh and the two back walls, ray-cast per pixel
    (orthographic ray P0 + t f through the pixel), with grid lines, z levels and box edges.
    Drawn once per layout and colour range; the surface is drawn over it every frame."""
    for py in range(y0, y1):
        r = ti.Vector([par[P_RX], par[P_RY], par[P_RZ]])
        u = ti.Vector([par[P_UX], par[P_UY], par[P_UZ]])
        f = ti.Vector([par[P_FX], par[P_FY], par[P_FZ]])
        o3x, o3y, s3 = par[P_O3X], par[P_O3Y], par[P_S3]
        centre = ti.Vector([par[P_CX], par[P_CY], 0.0])
        Lx, Ly, zh = par[P_LX], par[P_LY], par[P_ZH]
        g = par[P_GRID]
        walls = ti.Vector([par[P_WALLX], par[P_WALLY]])
        n_zt = ti.cast(par[P_NZT], ti.i32)
        px_world = 1.0 / s3
        b_ = -(py + 0.5 - o3y) / s3
        for px in range(x0, x1):
            c = ti.Vector([BG[0], BG[1], BG[2]], dt=ti.f32)
            # orthographic ray through the pixel: P0 on the view plane, direction f
            a_ = (px + 0.5 - o3x) / s3
            p0 = centre + a_ * r + b_ * u
            best = ti.f64(1e30)
            grey = ti.f64(-1.0)
            if ti.abs(f[2]) > 1e-9:  # floor z = -zh
                t = (-zh - p0[2]) / f[2]
                q = p0 + t * f
                if 0 <= q[0] <= Lx and 0 <= q[1] <= Ly and t < best:
                    best = t
                    dl = ti.min(grid_line_dist(q[0], g), grid_line_dist(q[1], g))
                    de = ti.min(ti.min(q[0], Lx - q[0]), ti.min(q[1], Ly - q[1]))
                    grey = blend(FLOOR_GREY, GRID_GREY, line_alpha(dl / px_world, 0.5))
                    grey = blend(grey, EDGE_GREY, line_alpha(de / px_world, 0.6))
            for wall in ti.static(range(2)):  # the back walls x = WALLX and y = WALLY
                fw = f[wall]
                if ti.abs(fw) > 1e-9:
                    w_at = walls[wall]
                    t = (w_at - p0[wall]) / fw
                    q = p0 + t * f
                    other = q[1 - wall]
                    span = Ly if wall == 0 else Lx
                    if 0 <= other <= span and -zh <= q[2] <= zh and t < best:
                        best = t
                        dl = grid_line_dist(other, g)
                        for k in range(n_zt):
                            dl = ti.min(dl, ti.abs(q[2] - par[P_ZT + k]))
                        de = ti.min(ti.min(other, span - other), ti.min(q[2] + zh, zh - q[2]))
                        grey = blend(WALL_GREY, GRID_GREY, line_alpha(dl / px_world, 0.5))
                        grey = blend(grey, EDGE_GREY, line_alpha(de / px_world, 0.6))
            if grey >= 0:
                c = ti.Vector([grey, grey, grey], dt=ti.f32)
            backdrop[py, px] = pack(c)


@ti.kernel
def shade_view3d(zkey: ti.template(), mesh_s: ti.template(), mesh_h: ti.template(), mesh_n: ti.template(),
                 mx: ti.i32, my: ti.i32, lut: ti.template(), par: ti.template(), backdrop: ti.template(),
                 img: ti.template(), x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32):
    """Colour of each pixel of the 3D panel: the surface, else the (cached) floor, walls and background.

    Resets the visibility buffer behind itself, so the next frame starts clean.
    """
    for py in range(y0, y1):
        L = ti.Vector([par[P_LX3], par[P_LY3], par[P_LZ3]])
        lines = par[P_MESHLINES] > 0
        amb, dif = par[P_AMB], par[P_DIF]
        for px in range(x0, x1):
            key = zkey[py, px]
            c = ti.Vector([BG[0], BG[1], BG[2]], dt=ti.f32)
            if key < (ti.cast(1, ti.i64) << ZMAX_SHIFT):
                tri = ti.cast(key - ((key >> 32) << 32), ti.i32)
                half, ia, ja, ib, jb, ic, jc = triangle_nodes(tri, my)
                ax, ay = mesh_s[ia, ja, 0], mesh_s[ia, ja, 1]
                bx, by = mesh_s[ib, jb, 0], mesh_s[ib, jb, 1]
                cx, cy = mesh_s[ic, jc, 0], mesh_s[ic, jc, 1]
                w0, w1, w2, area = edge_weights(ax, ay, bx, by, cx, cy, px + 0.5, py + 0.5)
                h = w0 * mesh_h[ia, ja] + w1 * mesh_h[ib, jb] + w2 * mesh_h[ic, jc]
                n = ti.Vector([0.0, 0.0, 0.0])
                for k in ti.static(range(3)):
                    n[k] = w0 * mesh_n[ia, ja, k] + w1 * mesh_n[ib, jb, k] + w2 * mesh_n[ic, jc, k]
                n = n.normalized()
                shade = amb + dif * ti.max(0.0, n.dot(L))
                c = lut_colour(lut, h) * ti.cast(shade, ti.f32)
                if lines:
                    # the two grid edges of the triangle (not its diagonal): distance in pixels
                    # to the edge opposite vertex k is |w_k| * 2|area| / |edge|
                    e_ab = ti.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
                    e_bc = ti.sqrt((cx - bx) ** 2 + (cy - by) ** 2)
                    e_ca = ti.sqrt((ax - cx) ** 2 + (ay - cy) ** 2)
                    a2 = ti.abs(area)
                    d1 = 1e9
                    d2 = 1e9
                    if half == 0:  # grid edges ab (opposite c) and bc (opposite a)
                        d1 = ti.abs(w2) * a2 / ti.max(e_ab, 1e-9)
                        d2 = ti.abs(w0) * a2 / ti.max(e_bc, 1e-9)
                    else:  # grid edges bc (opposite a) and ca (opposite b)
                        d1 = ti.abs(w0) * a2 / ti.max(e_bc, 1e-9)
                        d2 = ti.abs(w1) * a2 / ti.max(e_ca, 1e-9)
                    a = 0.45 * line_alpha(ti.min(d1, d2), 0.45)
                    c = blend(c, ti.Vector([0.0, 0.0, 0.0], dt=ti.f32), ti.cast(a, ti.f32))
            else:
                c = unpack(backdrop[py, px])
            img[py, px] = pack(c)
            zkey[py, px] = ti.cast(1, ti.i64) << ZMAX_SHIFT


@ti.kernel
def normalise_view(view: ti.template(), view_s: ti.template(), nvx: ti.i32, nvy: ti.i32, par: ti.template()):
    """view_s = norm(view) per node, so the pixels interpolate s instead of taking a log each."""
    for a in range(nvx):
        vmax, c, logk = par[P_VMAX], par[P_LINC], par[P_LOGK]
        for b in range(nvy):
            view_s[a, b] = ti.cast(norm_value(ti.cast(view[a, b], ti.f64), vmax, c, logk), ti.f32)


@ti.kernel
def shade_map(view_s: ti.template(), nvx: ti.i32, nvy: ti.i32, rpos: ti.template(), n_robots: ti.i32,
              lut: ti.template(), vor_ink: ti.types.vector(3, ti.f32), frame_ink: ti.types.vector(3, ti.f32),
              par: ti.template(), img: ti.template(), x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32):
    """Top view: field colour at each pixel centre, Voronoi boundaries, the colour bar, frames.

    World (x, y) of pixel (px, py): x = (px + 1/2 - MX0)/MS, y = Ly - (py + 1/2 - MY0)/MS;
    colour = table(bilinear of the normalised node values view_s).
    Voronoi: with i the nearest robot (ties to the lower index), the distance to
    the boundary of cell i is min over k != i of (|q-p_k|^2 - |q-p_i|^2) / (2 |p_k - p_i|),
    the distance to the bisector of i and k.
    """
    for py in range(y0, y1):
        ms = par[P_MS]
        Lx, Ly = par[P_LX], par[P_LY]
        mx0 = par[P_MX0]
        mw = Lx * ms
        mh = Ly * ms
        vor_hw = par[P_VOR_HW]
        cbx0, cbx1, cby0, cby1 = par[P_CBX0], par[P_CBX1], par[P_CBY0], par[P_CBY1]
        gy = py + 0.5 - par[P_MY0]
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
                    best = 0
                    bd = ti.f64(1e300)
                    for r in range(n_robots):
                        d2 = (wx - rpos[r, 0]) ** 2 + (wy - rpos[r, 1]) ** 2
                        if d2 < bd:
                            bd = d2
                            best = r
                    bx, by = rpos[best, 0], rpos[best, 1]
                    dmin = ti.f64(1e300)
                    for r in range(n_robots):
                        if r != best:
                            ex = rpos[r, 0] - bx
                            ey = rpos[r, 1] - by
                            sep2 = ex * ex + ey * ey
                            if sep2 > 1e-24:
                                d2 = (wx - rpos[r, 0]) ** 2 + (wy - rpos[r, 1]) ** 2
                                dmin = ti.min(dmin, (d2 - bd) / (2.0 * ti.sqrt(sep2)))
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


@ti.kernel
def ink_discs(discs: ti.template(), n: ti.i32, ink: ti.template(), par: ti.template(),
              x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32):
    """Filled discs (fill >= 0) with an outline, or rings (fill < 0), optionally dashed.

    discs[k] = (x, y [world], radius [px], outline width [px], fill colour, outline colour, layer, dashes).
    Coverage of the disc edge: clamp(R + 1/2 - d, 0, 1) (one-pixel antialiasing).
    """
    for k in range(n):
        cxp = par[P_MX0] + discs[k, 0] * par[P_MS]
        cyp = par[P_MY0] + (par[P_LY] - discs[k, 1]) * par[P_MS]
        R = ti.cast(discs[k, 2], ti.f64)
        ow = ti.cast(discs[k, 3], ti.f64)
        fill = ti.cast(discs[k, 4], ti.i32)
        line = ti.cast(discs[k, 5], ti.i32)
        layer = ti.cast(discs[k, 6], ti.i32)
        dashes = ti.cast(discs[k, 7], ti.i32)
        ext = R + ow + 1.0
        qx0 = ti.max(x0, ti.cast(ti.floor(cxp - ext), ti.i32))
        qx1 = ti.min(x1 - 1, ti.cast(ti.ceil(cxp + ext), ti.i32))
        qy0 = ti.max(y0, ti.cast(ti.floor(cyp - ext), ti.i32))
        qy1 = ti.min(y1 - 1, ti.cast(ti.ceil(cyp + ext), ti.i32))
        for py in range(qy0, qy1 + 1):
            for px in range(qx0, qx1 + 1):
                dx = px + 0.5 - cxp
                dy = py + 0.5 - cyp
                d = ti.sqrt(dx * dx + dy * dy)
                cov = ti.f64(0.0)
                colour = line
                if fill >= 0:
                    cov = ti.math.clamp(R + 0.5 - d, 0.0, 1.0)
                    if d < R - ow:
                        colour = fill
                else:
                    cov = line_alpha(ti.abs(d - R), 0.5 * ow)
                    if dashes > 0:
                        ang = ti.atan2(dy, dx) + math.pi
                        if ti.cast(ti.floor(ang / (2 * math.pi) * 2 * dashes), ti.i32) % 2 == 1:
                            cov = 0.0
                if cov > 0.0:
                    ti.atomic_max(ink[py, px], ink_key(layer, cov, colour))


@ti.kernel
def ink_segments(segs: ti.template(), n: ti.i32, ink: ti.template(), par: ti.template(),
                 x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32):
    """Line segments with round caps: segs[k] = (x0, y0, x1, y1 [world], width [px], colour, layer, dash [px])."""
    for k in range(n):
        ax = par[P_MX0] + segs[k, 0] * par[P_MS]
        ay = par[P_MY0] + (par[P_LY] - segs[k, 1]) * par[P_MS]
        bx = par[P_MX0] + segs[k, 2] * par[P_MS]
        by = par[P_MY0] + (par[P_LY] - segs[k, 3]) * par[P_MS]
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


# --- geometry of a frame (NumPy, once per frame size) ---------------------------

@dataclass(frozen=True)
class Layout:
    """Where everything goes in a width x height frame of a Lx x Ly domain."""

    width: int
    height: int
    Lx: float
    Ly: float
    azimuth_deg: float = -37.5  # MATLAB's default 3D view, as the paper's surf plots
    elevation_deg: float = 30.0

    @property
    def header(self) -> int:
        return max(16, round(0.075 * self.height))

    @property
    def ui(self) -> float:
        """Pixel scale of markers and text: 1 at a 512 x 512 panel."""
        return max(0.45, min(self.width / 2, self.height) / 512)

    @property
    def left(self) -> tuple[int, int, int, int]:
        return 0, self.width // 2, self.header, self.height

    @property
    def right(self) -> tuple[int, int, int, int]:
        return self.width // 2, self.width, self.header, self.height

    @property
    def map_rect(self) -> tuple[float, float, float]:
        """(x of world x = 0, y of world y = Ly, pixels per world unit)."""
        x0, x1, y0, y1 = self.right
        pw, ph = x1 - x0, y1 - y0
        ml, mr, mt, mb = 0.085 * pw, 0.2 * pw, 0.035 * ph, 0.085 * ph
        aw, ah = pw - ml - mr, ph - mt - mb
        s = min(aw / self.Lx, ah / self.Ly)
        return x0 + ml + 0.5 * (aw - s * self.Lx), y0 + mt + 0.5 * (ah - s * self.Ly), s

    def to_px(self, xy) -> np.ndarray:
        """World (..., 2) -> pixel (..., 2) of the top view (the kernels' mapping)."""
        mx0, my0, s = self.map_rect
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack([mx0 + xy[..., 0] * s, my0 + (self.Ly - xy[..., 1]) * s], -1)

    @property
    def colourbar(self) -> tuple[float, float, float, float]:
        mx0, my0, s = self.map_rect
        pw = self.right[1] - self.right[0]
        x0 = mx0 + s * self.Lx + 0.05 * pw
        return x0, x0 + max(6.0, 0.03 * pw), my0, my0 + s * self.Ly

    @property
    def z_half(self) -> float:
        """Half height of the 3D box [world units]: the norm's +-1."""
        return 0.35 * max(self.Lx, self.Ly)

    def camera(self):
        """Orthographic camera: right, up, forward (away from the viewer), unit vectors."""
        az, el = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        # MATLAB: az measured from -y, counter-clockwise seen from above
        toward = np.array([math.sin(az), -math.cos(az)])  # horizontal direction to the viewer
        fh = -toward
        r = np.array([fh[1], -fh[0], 0.0])
        u = np.array([math.sin(el) * fh[0], math.sin(el) * fh[1], math.cos(el)])
        f = np.array([math.cos(el) * fh[0], math.cos(el) * fh[1], -math.sin(el)])
        return r, u, f

    def box_corners(self) -> np.ndarray:
        zh = self.z_half
        return np.array([(x, y, z) for x in (0, self.Lx) for y in (0, self.Ly) for z in (-zh, zh)])

    @property
    def view3d(self) -> tuple[float, float, float, float, float]:
        """(S3 px per world unit, O3x, O3y, depth min, depth max) fitting the box in the left panel."""
        r, u, f = self.camera()
        P = self.box_corners() - np.array([self.Lx / 2, self.Ly / 2, 0.0])
        a, b, d = P @ r, P @ u, P @ f
        x0, x1, y0, y1 = self.left
        m = 0.1 * (x1 - x0)
        s = min((x1 - x0 - 2 * m) / (a.max() - a.min()), (y1 - y0 - 1.4 * m) / (b.max() - b.min()))
        ox = 0.5 * (x0 + x1) - s * 0.5 * (a.max() + a.min())
        oy = 0.5 * (y0 + y1) + 0.15 * m + s * 0.5 * (b.max() + b.min())
        pad = 0.01 * (d.max() - d.min())
        return s, ox, oy, d.min() - pad, d.max() + pad

    def project(self, xyz) -> np.ndarray:
        """World (..., 3) -> pixel (..., 2) of the 3D view (the kernels' mapping)."""
        r, u, _ = self.camera()
        s, ox, oy, _, _ = self.view3d
        P = np.asarray(xyz, dtype=np.float64) - np.array([self.Lx / 2, self.Ly / 2, 0.0])
        return np.stack([ox + s * (P @ r), oy - s * (P @ u)], -1)

    def back_walls(self) -> tuple[float, float]:
        """x of the back wall parallel to y, y of the one parallel to x (the sides away from the viewer)."""
        _, _, f = self.camera()
        return (self.Lx if f[0] > 0 else 0.0), (self.Ly if f[1] > 0 else 0.0)

    def light(self) -> np.ndarray:
        """Light from above, over the viewer's left shoulder."""
        r, u, f = self.camera()
        v = -f + 0.9 * np.array([0.0, 0.0, 1.0]) - 0.5 * r
        return v / np.linalg.norm(v)


def grid_step(L: float) -> float:
    """Spacing of floor and tick lines: about five lines across the domain."""
    raw = L / 5
    e = 10.0 ** math.floor(math.log10(raw))
    for m in (1, 2, 2.5, 5, 10):
        if m * e >= raw * (1 - 1e-9):
            return m * e
    return 10 * e


def z_ticks(norm: cm.Norm) -> list[float]:
    """Concentrations marked on the colour bar and the back walls."""
    ticks = [-norm.vmax, 0.0, norm.vmax]
    if 0 < norm.linthresh < 0.5 * norm.vmax:
        ticks += [-norm.linthresh, norm.linthresh]
    return sorted(ticks)


# --- what is drawn ------------------------------------------------------------------

@dataclass
class Scene:
    """What stays the same in every frame of a run."""

    Lx: float
    Ly: float
    norm: cm.Norm
    sensors: np.ndarray  # (n_sensors, 2)
    obstacle_radius: np.ndarray  # (n_obstacles,)
    influence: float  # rho_0: drawn at obstacle radius + rho_0
    obstacle_paths: list = field(default_factory=list)  # (k, 2) waypoints per obstacle
    title: str = ""

    @classmethod
    def from_scenario(cls, sc, norm: cm.Norm, sensors=None):
        from ..layouts import sensor_positions

        return cls(Lx=sc.grid.Lx, Ly=sc.grid.Ly, norm=norm,
                   sensors=sensor_positions(sc) if sensors is None else np.asarray(sensors).reshape(-1, 2),
                   obstacle_radius=np.array([o.radius for o in sc.obstacles], dtype=np.float64),
                   influence=sc.avoidance.rho_0,
                   obstacle_paths=[np.asarray(o.waypoints, dtype=np.float64).reshape(-1, 2) for o in sc.obstacles],
                   title=sc.name)


@dataclass
class Frame:
    """What changes: the state at time t (the field goes into the renderer's view)."""

    t: float
    pos: np.ndarray  # (n_robots, 2)
    obstacles: np.ndarray  # (n_obstacles, 2)
    sources: np.ndarray  # (n_sources, 2)
    trails: list | None = None  # per robot, (k, 2) past positions, oldest first
    sensor_sum: float | None = None  # the header numbers: those of the series row of this step
    safe_fraction: float | None = None
    step: int = 0  # control step n of t = n dt


class Renderer:
    """The fields of one frame size and one view size; draws Frames of a Scene."""

    def __init__(self, width: int, height: int, nvx: int, nvy: int):
        if nvx < 2 or nvy < 2:
            raise ValueError(f"the field view needs at least 2 x 2 nodes, got {nvx} x {nvy} "
                             "(render.max_view must be >= 2)")
        self.W, self.H, self.nvx, self.nvy = width, height, nvx, nvy
        self.mx, self.my = min(nvx, MESH_MAX), min(nvy, MESH_MAX)
        self.view = ti.field(ti.f32, shape=(nvx, nvy))
        self.view_s = ti.field(ti.f32, shape=(nvx, nvy))
        self.img = ti.field(ti.u32, shape=(height, width))
        self.labels = ti.field(ti.u32, shape=(height, width))
        self.backdrop = ti.field(ti.u32, shape=(height, width))
        self.ink = ti.field(ti.i32, shape=(height, width))
        self.zkey = ti.field(ti.i64, shape=(height, width))
        # the kernels that read these buffers reset them, so they are filled once
        self.ink.fill(0)
        self.zkey.from_numpy(np.full((height, width), 1 << ZMAX_SHIFT, dtype=np.int64))
        self._labels_key = None
        self.mesh_h = ti.field(ti.f32, shape=(self.mx, self.my))
        self.mesh_s = ti.field(ti.f32, shape=(self.mx, self.my, 3))
        self.mesh_n = ti.field(ti.f32, shape=(self.mx, self.my, 3))
        self.par = ti.field(ti.f64, shape=(N_PAR,))
        self.lut = ti.field(ti.f32, shape=(cm.N_LUT, 3))
        self.lut.from_numpy((cm.diverging(cm.N_LUT) / 255.0).astype(np.float32))
        self.max_out = ti.field(ti.f64, shape=(1,))
        self._pal_index: dict = {}
        self.pal = ti.field(ti.f32, shape=(64, 3))
        self._pal_np = np.zeros((64, 3), dtype=np.float32)
        self.discs = self.segs = self.rpos = None
        self._caps = {"discs": 0, "segs": 0, "rpos": 0}
        self._src = {}

    # --- inputs ---------------------------------------------------------------------
    def upload(self, rho: np.ndarray) -> None:
        """The field as a plain (nx, ny) array, resampled onto the view."""
        rho = np.asarray(rho, dtype=np.float64)
        if rho.ndim != 2 or rho.shape[0] < 2 or rho.shape[1] < 2:
            raise ValueError(f"the field must be (nx, ny) with nx, ny >= 2, got shape {rho.shape}")
        if rho.shape == (self.nvx, self.nvy):
            self.view.from_numpy(rho.astype(np.float32))
            return
        src = self._src.get(rho.shape)
        if src is None:
            src = self._src[rho.shape] = ti.field(ti.f64, shape=(1, 1) + rho.shape)
        src.from_numpy(rho[None, None])
        resample_field(src, 0, 0, rho.shape[0], rho.shape[1], self.view, self.nvx, self.nvy)

    def resample(self, rho_field, b: int, parity: int) -> None:
        """The field straight from a Taichi field rho[b, parity, i, j]."""
        resample_field(rho_field, b, parity, rho_field.shape[2], rho_field.shape[3], self.view, self.nvx, self.nvy)

    def view_max_abs(self) -> float:
        max_abs(self.view, self.nvx, self.nvy, self.max_out)
        return float(self.max_out.to_numpy()[0])

    # --- drawing ----------------------------------------------------------------------
    def _colour(self, rgb) -> int:
        key = tuple(float(v) for v in rgb)
        k = self._pal_index.get(key)
        if k is None:
            k = len(self._pal_index)
            if k >= self._pal_np.shape[0]:
                grown = np.zeros((2 * k, 3), dtype=np.float32)
                grown[:k] = self._pal_np
                self._pal_np = grown
                self.pal = ti.field(ti.f32, shape=grown.shape)
            self._pal_index[key] = k
            self._pal_np[k] = np.asarray(rgb, dtype=np.float32) / 255.0
            self._pal_dirty = True
        return k

    def reserve(self, discs: int = 0, segs: int = 0) -> None:
        """Room for this many overlay items, so that a run's growing trails never reallocate
        (a new field means compiling the kernel that draws it again)."""
        for name, n, width in (("discs", discs, 8), ("segs", segs, 8)):
            if n > self._caps[name]:
                self._alloc(name, n, width)

    def _alloc(self, name: str, n: int, width: int) -> None:
        cap = max(16, 1 << max(0, n - 1).bit_length())
        setattr(self, name, ti.field(ti.f32, shape=(cap, width)))
        self._caps[name] = cap

    def _items(self, name: str, rows: np.ndarray, width: int):
        """Upload overlay items into a field of at least len(rows) rows (capacity grows by doubling)."""
        n = len(rows)
        if n > self._caps[name] or getattr(self, name) is None:
            self._alloc(name, n, width)
        if n:
            buf = np.zeros((self._caps[name], width), dtype=np.float32)
            buf[:n] = rows
            getattr(self, name).from_numpy(buf)
        return getattr(self, name), n

    def _set_par(self, lay: Layout, norm: cm.Norm) -> None:
        mx0, my0, s = lay.map_rect
        r, u, f = lay.camera()
        s3, ox, oy, dmin, dmax = lay.view3d
        wx, wy = lay.back_walls()
        light = lay.light()
        cb = lay.colourbar
        par = np.zeros(N_PAR)
        par[[P_MX0, P_MY0, P_MS, P_LX, P_LY]] = mx0, my0, s, lay.Lx, lay.Ly
        par[[P_VMAX, P_LINC, P_LOGK]] = norm.vmax, max(norm.linthresh, 0.0), norm.log_scale
        par[P_RX:P_RZ + 1], par[P_UX:P_UZ + 1], par[P_FX:P_FZ + 1] = r, u, f
        par[[P_S3, P_O3X, P_O3Y, P_CX, P_CY, P_ZH, P_DMIN, P_DMAX]] = (s3, ox, oy, lay.Lx / 2, lay.Ly / 2,
                                                                       lay.z_half, dmin, dmax)
        par[P_LX3:P_LZ3 + 1] = light
        # mesh lines where a cell spans at least 5 pixels on screen
        par[P_MESHLINES] = float(s3 * min(lay.Lx / (self.mx - 1), lay.Ly / (self.my - 1)) >= 5.0
                                 and self.mesh_lines)
        par[[P_WALLX, P_WALLY, P_GRID]] = wx, wy, grid_step(max(lay.Lx, lay.Ly))
        par[[P_CBX0, P_CBX1, P_CBY0, P_CBY1]] = cb
        par[P_VOR_HW] = 0.6 * lay.ui
        par[[P_AMB, P_DIF]] = self.ambient, self.diffuse
        zt = [lay.z_half * float(norm(v)) for v in z_ticks(norm)][:N_ZT]
        par[P_NZT] = len(zt)
        par[P_ZT:P_ZT + len(zt)] = zt
        self.par.from_numpy(par)

    # drawing options (tests switch them off to see bare colours)
    mesh_lines = True
    ambient, diffuse = AMBIENT, DIFFUSE  # Lambert: shade = ambient + diffuse max(0, n . light)

    def draw(self, scene: Scene, frame: Frame, text: bool = True) -> np.ndarray:
        """The frame as (height, width, 3) uint8; the field must be in the view already."""
        return np.asarray(self.draw_image(scene, frame, text))

    def draw_image(self, scene: Scene, frame: Frame, text: bool = True):
        """The frame as a Pillow RGB image (what the GIF writer quantises)."""
        from PIL import Image

        lay = Layout(self.W, self.H, scene.Lx, scene.Ly)
        self._set_par(lay, scene.norm)
        self._set_labels(lay, scene, text)
        W, H = self.W, self.H
        x0, x1, _, _ = lay.left
        normalise_view(self.view, self.view_s, self.nvx, self.nvy, self.par)
        mesh_nodes(self.view_s, self.nvx, self.nvy, self.mesh_h, self.mesh_s, self.mx, self.my, self.par)
        mesh_normals(self.mesh_h, self.mesh_n, self.mx, self.my, self.par)
        raster_mesh(self.mesh_s, self.mx, self.my, self.zkey, self.par, x0, x1, 0, H)
        shade_view3d(self.zkey, self.mesh_s, self.mesh_h, self.mesh_n, self.mx, self.my, self.lut, self.par,
                     self.backdrop, self.img, x0, x1, 0, H)
        pos = np.asarray(frame.pos, dtype=np.float64).reshape(-1, 2)
        rpos, n_r = self._items("rpos", pos, 2)
        rx0, rx1, _, _ = lay.right
        shade_map(self.view_s, self.nvx, self.nvy, rpos, n_r, self.lut,
                  [v / 255.0 for v in cm.INK["voronoi"]], [v / 255.0 for v in cm.INK["frame"]],
                  self.par, self.img, rx0, rx1, 0, H)
        discs, segs = self._overlays(lay, scene, frame, pos)
        if self._pal_dirty:
            if self.pal.shape[0] != self._pal_np.shape[0]:
                self.pal = ti.field(ti.f32, shape=self._pal_np.shape)
            self.pal.from_numpy(self._pal_np)
            self._pal_dirty = False
        df, nd = self._items("discs", discs, 8)
        sf, ns = self._items("segs", segs, 8)
        _, _, ry0, ry1 = lay.right
        if ns:
            ink_segments(sf, ns, self.ink, self.par, rx0, rx1, ry0, ry1)
        if nd:
            ink_discs(df, nd, self.ink, self.par, rx0, rx1, ry0, ry1)
        composite(self.img, self.ink, self.pal, self.labels, W, H)
        rgba = self.img.to_numpy().view(np.uint8).reshape(H, W, 4)
        im = Image.fromarray(rgba, "RGBA").convert("RGB")
        if text:
            tx.annotate(im, lay, frame)
        return im

    def _set_labels(self, lay: Layout, scene: Scene, text: bool) -> None:
        """The text that is the same in every frame, drawn once by Pillow and blended by ``composite``."""
        key = (lay, scene.norm, scene.title, text)
        if key == self._labels_key:
            return
        draw_backdrop(self.par, self.backdrop, lay.left[0], lay.left[1], 0, self.H)
        if text:
            rgba = tx.label_layer(lay, scene, z_ticks(scene.norm), grid_step(max(scene.Lx, scene.Ly)))
        else:
            rgba = np.zeros((self.H, self.W, 4), dtype=np.uint8)
        self.labels.from_numpy(np.ascontiguousarray(rgba).view(np.uint32).reshape(self.H, self.W))
        self._labels_key = key

    _pal_dirty = True

    def _overlays(self, lay: Layout, scene: Scene, frame: Frame, pos: np.ndarray):
        """Rows of ink_discs and ink_segments for one frame (world coordinates, pixel sizes)."""
        ui = lay.ui
        s = lay.map_rect[2]
        discs, segs = [], []
        q = scene.sensors
        # sensors only where they stay apart on screen
        if len(q) and s * math.sqrt(scene.Lx * scene.Ly / len(q)) >= 4.0:
            c = self._colour(cm.INK["sensor"])
            discs.append(np.column_stack([q, np.full((len(q), 6), (1.25 * ui, 0.0, c, c, L_SENSOR, 0))]))
        for path in scene.obstacle_paths:
            if len(path) > 1:
                c = self._colour(cm.INK["path"])
                segs.append(np.column_stack([path[:-1], path[1:],
                                             np.full((len(path) - 1, 4), (1.2 * ui, c, L_PATH, 5 * ui))]))
        if frame.trails is not None:
            halo = self._colour(cm.INK["white"])
            for r, tr in enumerate(frame.trails):
                tr = np.asarray(tr, dtype=np.float64).reshape(-1, 2)
                if r < len(pos):
                    tr = np.vstack([tr, pos[r:r + 1]])
                if len(tr) > 1:
                    c = self._colour(cm.robot_colour(r))
                    ends = np.column_stack([tr[:-1], tr[1:]])
                    segs.append(np.column_stack([ends, np.full((len(ends), 4), (1.8 * ui, c, L_TRAIL, 0))]))
                    # a light halo keeps a trail visible over field colours of its own hue
                    segs.append(np.column_stack([ends, np.full((len(ends), 4), (3.6 * ui, halo, L_HALO, 0))]))
        black = self._colour(cm.INK["obstacle"])
        ring = self._colour(cm.INK["influence"])
        for k, o in enumerate(np.asarray(frame.obstacles).reshape(-1, 2)):
            rad = scene.obstacle_radius[k] if k < len(scene.obstacle_radius) else 0.0
            discs.append(np.array([[o[0], o[1], max(rad * s, 4.5 * ui), 0.0, black, black, L_OBSTACLE, 0]]))
            discs.append(np.array([[o[0], o[1], (rad + scene.influence) * s, 1.3 * ui, -1, ring, L_RING, 12]]))
        src = self._colour(cm.INK["source"])
        arm = 6.0 * ui / s
        for p in np.asarray(frame.sources).reshape(-1, 2):
            segs.append(np.array([[p[0] - arm, p[1] - arm, p[0] + arm, p[1] + arm, 2.4 * ui, src, L_SOURCE, 0],
                                  [p[0] - arm, p[1] + arm, p[0] + arm, p[1] - arm, 2.4 * ui, src, L_SOURCE, 0]]))
        dark = self._colour(cm.INK["black"])
        for r, p in enumerate(pos):
            c = self._colour(cm.robot_colour(r))
            discs.append(np.array([[p[0], p[1], robot_radius_px(lay, len(pos)), 1.4 * ui, c, dark, L_ROBOT, 0]]))
        d = np.vstack(discs) if discs else np.zeros((0, 8))
        g = np.vstack(segs) if segs else np.zeros((0, 8))
        return d, g


def robot_radius_px(lay: Layout, n_robots: int) -> float:
    """Big enough for a number inside while there are few robots; smaller for swarms."""
    base = 8.5 * lay.ui
    return base if n_robots <= 16 else max(2.5 * lay.ui, base * math.sqrt(16 / n_robots))


def get_renderer(width: int, height: int, nvx: int, nvy: int) -> Renderer:
    """One Renderer (and one compilation of its kernels) per frame and view size,
    for this Taichi runtime (runtime.cache: a re-initialised Taichi frees every field)."""
    from ..runtime import cache

    renderers = cache("renderers")
    key = (width, height, nvx, nvy)
    if key not in renderers:
        renderers[key] = Renderer(width, height, nvx, nvy)
    return renderers[key]


def view_size(nx: int, ny: int, max_view: int) -> tuple[int, int]:
    """Nodes a side of the field view: the grid, or at most max_view (and at least 2)."""
    return max(2, min(nx, max_view)), max(2, min(ny, max_view))


def render_frame(data: dict, sc, norm: cm.Norm | None = None, width: int | None = None,
                 height: int | None = None, text: bool = True) -> np.ndarray:
    """A frame from plain arrays, e.g. one time of snapshots.npz.

    data: rho (nx, ny); pos (n_robots, 2); optional obstacles (n_ob, 2),
    sources (n_src, 2), sensors (n_s, 2), trails (per robot (k, 2)), t, readings (n_s,).
    norm: the colour range; default :func:`colormap.choose_norm` with max |rho| of this field.
    Returns (height, width, 3) uint8.
    """
    rho = np.asarray(data["rho"], dtype=np.float64)
    W = width or sc.render.width
    H = height or sc.render.height
    nvx, nvy = view_size(rho.shape[0], rho.shape[1], sc.render.max_view)
    rnd = get_renderer(W, H, nvx, nvy)
    rnd.upload(rho)
    if norm is None:
        norm = cm.choose_norm(sc, float(np.abs(rho).max()))
    scene = Scene.from_scenario(sc, norm, sensors=data.get("sensors"))
    readings = data.get("readings")
    t = float(data.get("t", 0.0))
    lo, hi = sc.sensors.safe_min, sc.sensors.safe_max
    frame = Frame(
        t=t,
        pos=np.asarray(data.get("pos", np.zeros((0, 2)))).reshape(-1, 2),
        obstacles=np.asarray(data.get("obstacles", np.zeros((0, 2)))).reshape(-1, 2),
        sources=np.asarray(data.get("sources", np.zeros((0, 2)))).reshape(-1, 2),
        trails=data.get("trails"),
        sensor_sum=float(np.sum(readings)) if readings is not None and len(readings) else None,
        safe_fraction=(float(np.mean((readings >= lo) & (readings <= hi)))
                       if readings is not None and len(readings) else None),
    )
    return rnd.draw(scene, frame, text=text)


__all__ = ["Layout", "Scene", "Frame", "Renderer", "get_renderer", "render_frame", "view_size", "z_ticks",
           "grid_step", "robot_radius_px", "resample_field", "max_abs"]
