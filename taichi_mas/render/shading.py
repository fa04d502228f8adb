"""What the frame kernels share: their parameters (FrameParams), depth-key
and colour constants, the overlay layers, and small functions (colour
lookup, bilinear sampling, edge weights, blending)."""


import taichi as ti

from .. import fmath

vec2 = ti.types.vector(2, ti.f64)
vec3 = ti.types.vector(3, ti.f64)
N_Z_LEVELS = 8  # room for the back walls' z levels (layout.z_ticks gives 3 or 5)


@ti.dataclass
class FrameParams:
    """What the kernels of a frame read, by name: one element of a 0-d field
    (Renderer.params), written by one launch (raster.write_params) when the
    layout or the colour range changes, and read by each kernel as
    ``fp = frame[None]``. Not an argument of every kernel:
    Taichi packs a struct argument member by member in Python at every
    launch, about 0.9 ms for these 40 members against 0.04 ms for a field,
    which made a 512 x 256 frame 3.5 times slower. Every member is 8 bytes,
    because a field mixing 4- and 8-byte members is misplaced by Taichi's
    SPIR-V backend (fields.py): the reals are f64 whatever the field
    precision, the flags i64, 1 or 0 (with a u1 member Taichi 1.7.4 on
    lavapipe failed to create the kernel's pipeline)."""

    # the top view: world (0, Ly) at pixel (map_x0, map_y0), map_scale pixels per world unit
    map_x0: ti.f64
    map_y0: ti.f64
    map_scale: ti.f64
    lx: ti.f64  # the domain [0, lx] x [0, ly]
    ly: ti.f64
    voronoi_half_width: ti.f64  # [px]
    colourbar_x0: ti.f64  # the colour bar's box [px]
    colourbar_x1: ti.f64
    colourbar_y0: ti.f64
    colourbar_y1: ti.f64
    # the colour (and height) norm, colormap.Norm: v / vmax, or with logarithmic = 1
    # sign(v) log(1 + |v| / linthresh) log_scale; clipped to [-1, 1]
    logarithmic: ti.i64
    vmax: ti.f64
    linthresh: ti.f64
    log_scale: ti.f64
    # the 3D view (Layout.camera, Layout.view3d): a world point P, measured from
    # (centre_x, centre_y, 0), is drawn at pixel (origin_x + scale P.right,
    # origin_y - scale P.up), at depth P.forward
    right: vec3
    up: vec3
    forward: vec3
    scale: ti.f64  # [px per world unit]
    origin_x: ti.f64
    origin_y: ti.f64
    centre_x: ti.f64
    centre_y: ti.f64
    z_half: ti.f64  # the box's half height: the norm's +-1
    depth_min: ti.f64  # the depth range the depth keys quantise
    depth_max: ti.f64
    back_walls: vec2  # x of the back wall parallel to y, y of the one parallel to x (Layout.back_walls)
    grid_step: ti.f64  # [world units] of the floor's and walls' lines
    z_levels: ti.types.vector(N_Z_LEVELS, ti.f64)  # heights of the walls' level lines, the first n_z_levels
    n_z_levels: ti.i64
    light: vec3  # unit vector towards the light
    ambient: ti.f64  # Lambert: shade = ambient + diffuse max(0, n . light)
    diffuse: ti.f64
    mesh_lines: ti.i64  # 1: the mesh's grid lines on the surface

    @ti.func
    def norm(self, v):
        """Concentration -> [-1, 1] (colormap.Norm)."""
        s = ti.f64(0.0)
        if self.logarithmic:
            s = ti.math.sign(v) * fmath.log(1.0 + ti.abs(v) / self.linthresh) * self.log_scale
        else:
            s = v / self.vmax
        return ti.math.clamp(s, -1.0, 1.0)

    @ti.func
    def map_px(self, x, y):
        """World (x, y) -> pixel (x, y) of the top view (Layout.to_px)."""
        return self.map_x0 + x * self.map_scale, self.map_y0 + (self.ly - y) * self.map_scale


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
