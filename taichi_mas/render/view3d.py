"""The field view and the 3D view: the field resampled to the view, the
height-field mesh projected and rasterised into a depth-key buffer, the
backdrop, and the shaded 3D panel."""


import taichi as ti

from .shading import (BARY_EPS, BG, DEPTH_BITS, EDGE_GREY, FLOOR_GREY, GRID_GREY, WALL_GREY, ZMAX_SHIFT,
                      blend, edge_weights, lut_colour, sample, triangle_nodes)

# --- the field view and the 3D view ---------------------------------------------
KEY64, DEPTH, TRIANGLE = range(3)  # raster_mesh's stages
NONE32 = 2 ** 31 - 1  # "no triangle here" in the 32-bit buffers: above any depth (< 2^DEPTH_BITS) or triangle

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
def max_abs(view: ti.template(), nvx: ti.i32, nvy: ti.i32, row_max: ti.template(), out: ti.template()):
    """out[0] = max |view|: per row, then over the rows (no f64 atomic, which
    Taichi's SPIR-V has no valid form of)."""
    for a in range(nvx):
        m = ti.f64(0.0)
        for c in range(nvy):
            m = ti.max(m, ti.abs(ti.cast(view[a, c], ti.f64)))
        row_max[a] = m
    for _ in range(1):
        m = ti.f64(0.0)
        for a in range(nvx):
            m = ti.max(m, row_max[a])
        out[0] = m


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
               mx: ti.i32, my: ti.i32, frame: ti.template()):
    """Height h = norm(rho) of each mesh node (bilinear in the normalised view) and its
    screen position (x, y, depth).

    Orthographic camera: right r, up u, forward f (away from the viewer);
    world point P = (x - cx, y - cy, zh h); screen = origin + scale (P.r, -P.u); depth = P.f.
    """
    fp = frame[None]
    for i in range(mx):
        for j in range(my):
            fx = i * (nvx - 1.0) / (mx - 1.0)
            fy = j * (nvy - 1.0) / (my - 1.0)
            h = sample(view_s, nvx, nvy, fx, fy)
            x = i * fp.lx / (mx - 1.0) - fp.centre_x
            y = j * fp.ly / (my - 1.0) - fp.centre_y
            z = fp.z_half * h
            r, u, f = fp.right, fp.up, fp.forward
            mesh_h[i, j] = ti.cast(h, ti.f32)
            mesh_s[i, j, 0] = ti.cast(fp.origin_x + fp.scale * (x * r[0] + y * r[1] + z * r[2]), ti.f32)
            mesh_s[i, j, 1] = ti.cast(fp.origin_y - fp.scale * (x * u[0] + y * u[1] + z * u[2]), ti.f32)
            mesh_s[i, j, 2] = ti.cast(x * f[0] + y * f[1] + z * f[2], ti.f32)


@ti.kernel
def mesh_normals(mesh_h: ti.template(), mesh_n: ti.template(), mx: ti.i32, my: ti.i32, frame: ti.template()):
    """Unit normals (-dz/dx, -dz/dy, 1)/|.| by central differences (one-sided at the edges)."""
    fp = frame[None]
    for i in range(mx):
        dx = fp.lx / (mx - 1.0)
        dy = fp.ly / (my - 1.0)
        for j in range(my):
            i0 = ti.max(i - 1, 0)
            i1 = ti.min(i + 1, mx - 1)
            j0 = ti.max(j - 1, 0)
            j1 = ti.min(j + 1, my - 1)
            zx = fp.z_half * (mesh_h[i1, j] - mesh_h[i0, j]) / ((i1 - i0) * dx)
            zy = fp.z_half * (mesh_h[i, j1] - mesh_h[i, j0]) / ((j1 - j0) * dy)
            n = ti.Vector([-zx, -zy, 1.0]).normalized()
            for k in ti.static(range(3)):
                mesh_n[i, j, k] = ti.cast(n[k], ti.f32)


@ti.kernel
def raster_mesh(mesh_s: ti.template(), mx: ti.i32, my: ti.i32, zkey: ti.template(), ztri: ti.template(),
                frame: ti.template(), x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32, stage: ti.template()):
    """Per pixel of the panel [x0, x1) x [y0, y1), the nearest fragment: the
    least depth, and at equal depth the least triangle, so the result does
    not depend on thread order. stage KEY64: zkey (i64) = atomic min of
    depth << 32 | triangle id, in one pass. Where there are no 64-bit
    atomics (SPIR-V), two passes of 32-bit ones: DEPTH, zkey (i32) = the
    least depth; then TRIANGLE, ztri = the least triangle at that depth."""
    fp = frame[None]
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
            dmin = fp.depth_min
            dspan = fp.depth_max - fp.depth_min
            for py in range(qy0, qy1 + 1):
                for px in range(qx0, qx1 + 1):
                    w0, w1, w2, area = edge_weights(ax, ay, bx, by, cx, cy, px + 0.5, py + 0.5)
                    if ti.abs(area) > 1e-12 and w0 >= -BARY_EPS and w1 >= -BARY_EPS and w2 >= -BARY_EPS:
                        d = w0 * ad + w1 * bd + w2 * cd
                        dq = ti.math.clamp((d - dmin) / dspan, 0.0, 1.0) * (1 << DEPTH_BITS)
                        if ti.static(stage == KEY64):
                            key = (ti.cast(dq, ti.i64) << 32) | ti.cast(tri, ti.i64)
                            ti.atomic_min(zkey[py, px], key)
                        elif ti.static(stage == DEPTH):
                            ti.atomic_min(zkey[py, px], ti.cast(dq, ti.i32))
                        elif ti.cast(dq, ti.i32) == zkey[py, px]:
                            ti.atomic_min(ztri[py, px], tri)


@ti.func
def line_alpha(dist_px, half_width):
    return ti.math.clamp(half_width + 0.5 - dist_px, 0.0, 1.0)


@ti.func
def grid_line_dist(w, spacing):
    """Distance (world) from coordinate w to the nearest multiple of spacing."""
    k = ti.floor(w / spacing + 0.5)
    return ti.abs(w - k * spacing)


@ti.kernel
def draw_backdrop(frame: ti.template(), backdrop: ti.template(), x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32):
    """The 3D panel without the surface: floor z = -zh and the two back walls, ray-cast per pixel
    (orthographic ray P0 + t f through the pixel), with grid lines, z levels and box edges.
    Drawn once per layout and colour range; the surface is drawn over it every frame."""
    fp = frame[None]
    for py in range(y0, y1):
        r, u, f = fp.right, fp.up, fp.forward
        o3x, o3y, s3 = fp.origin_x, fp.origin_y, fp.scale
        centre = ti.Vector([fp.centre_x, fp.centre_y, 0.0])
        Lx, Ly, zh = fp.lx, fp.ly, fp.z_half
        g = fp.grid_step
        walls = fp.back_walls
        px_world = 1.0 / s3
        b_ = -(py + 0.5 - o3y) / s3
        for px in range(x0, x1):
            c = ti.Vector([BG[0], BG[1], BG[2]], dt=ti.f32)
            # orthographic ray through the pixel: P0 on the view plane, direction f
            a_ = (px + 0.5 - o3x) / s3
            p0 = centre + a_ * r + b_ * u
            hit = False  # the ray meets the floor or a wall
            best = ti.f64(0.0)  # once hit: the ray parameter t of the nearest of them
            grey = ti.f64(0.0)  # and its grey
            if ti.abs(f[2]) > 1e-9:  # floor z = -zh
                t = (-zh - p0[2]) / f[2]
                q = p0 + t * f
                if 0 <= q[0] <= Lx and 0 <= q[1] <= Ly:
                    hit = True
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
                    if 0 <= other <= span and -zh <= q[2] <= zh and (not hit or t < best):
                        hit = True
                        best = t
                        dl = grid_line_dist(other, g)
                        for k in range(ti.cast(fp.n_z_levels, ti.i32)):
                            dl = ti.min(dl, ti.abs(q[2] - fp.z_levels[k]))
                        de = ti.min(ti.min(other, span - other), ti.min(q[2] + zh, zh - q[2]))
                        grey = blend(WALL_GREY, GRID_GREY, line_alpha(dl / px_world, 0.5))
                        grey = blend(grey, EDGE_GREY, line_alpha(de / px_world, 0.6))
            if hit:
                c = ti.Vector([grey, grey, grey], dt=ti.f32)
            backdrop[py, px] = pack(c)


@ti.func
def nearest_triangle(zkey: ti.template(), ztri: ti.template(), py, px):
    """(covered, triangle) of a pixel after raster_mesh, and its buffers reset for the next frame."""
    covered = False
    tri = 0
    if ti.static(zkey.dtype == ti.i64):
        key = zkey[py, px]
        covered = key < (ti.cast(1, ti.i64) << ZMAX_SHIFT)
        tri = ti.cast(key - ((key >> 32) << 32), ti.i32)
        zkey[py, px] = ti.cast(1, ti.i64) << ZMAX_SHIFT
    else:
        # both passes set: a pixel whose depth pass found a fragment that the
        # triangle pass did not match (a compiler rounding dq differently in
        # the two kernels) counts as uncovered rather than naming no triangle
        covered = zkey[py, px] < NONE32 and ztri[py, px] < NONE32
        tri = ztri[py, px]
        zkey[py, px] = NONE32
        ztri[py, px] = NONE32
    return covered, tri


@ti.kernel
def shade_view3d(zkey: ti.template(), ztri: ti.template(), mesh_s: ti.template(), mesh_h: ti.template(),
                 mesh_n: ti.template(),
                 mx: ti.i32, my: ti.i32, lut: ti.template(), frame: ti.template(), backdrop: ti.template(),
                 img: ti.template(), x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32):
    """Colour of each pixel of the 3D panel: the surface, else the (cached) floor, walls and background.

    Resets the visibility buffer behind itself, so the next frame starts clean.
    """
    fp = frame[None]
    for py in range(y0, y1):
        L = fp.light
        amb, dif = fp.ambient, fp.diffuse
        for px in range(x0, x1):
            covered, tri = nearest_triangle(zkey, ztri, py, px)
            c = ti.Vector([BG[0], BG[1], BG[2]], dt=ti.f32)
            if covered:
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
                if fp.mesh_lines:
                    # the two grid edges of the triangle (not its diagonal): distance in pixels
                    # to the edge opposite vertex k is |w_k| * 2|area| / |edge|
                    e_ab = ti.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
                    e_bc = ti.sqrt((cx - bx) ** 2 + (cy - by) ** 2)
                    e_ca = ti.sqrt((ax - cx) ** 2 + (ay - cy) ** 2)
                    a2 = ti.abs(area)
                    d = ti.abs(w0) * a2 / ti.max(e_bc, 1e-9)  # bc (opposite a) is a grid edge of both halves
                    if half == 0:  # the other, ab (opposite c)
                        d = ti.min(d, ti.abs(w2) * a2 / ti.max(e_ab, 1e-9))
                    else:  # ca (opposite b)
                        d = ti.min(d, ti.abs(w1) * a2 / ti.max(e_ca, 1e-9))
                    a = 0.45 * line_alpha(d, 0.45)
                    c = blend(c, ti.Vector([0.0, 0.0, 0.0], dt=ti.f32), ti.cast(a, ti.f32))
            else:
                c = unpack(backdrop[py, px])
            img[py, px] = pack(c)
