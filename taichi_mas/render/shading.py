"""What the frame kernels share: the parameter vector Renderer.par (its slot
names), depth-key and colour constants, the overlay layers, and small
functions (colour lookup, bilinear sampling, edge weights, blending)."""


import taichi as ti

from .. import fmath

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
L_EDGE, L_PATH, L_SENSOR, L_HALO, L_TRAIL, L_RING, L_OBSTACLE, L_SOURCE, L_ROBOT = 1, 2, 3, 4, 5, 6, 7, 8, 9


# --- small functions shared by the kernels -------------------------------------

@ti.func
def norm_value(v, vmax, c, logk):
    """Concentration -> [-1, 1] (colormap.Norm): linear below c, logarithmic above."""
    s = ti.f64(0.0)  # the view parameters are f64 whatever the field precision
    if logk > 0:
        s = ti.math.sign(v) * fmath.log(1.0 + ti.abs(v) / c) * logk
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
