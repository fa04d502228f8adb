"""The field view (render.view = "field"): the field big, the robots as dots.

The paper's view (raster.Renderer) suits a few robots on a small grid. With
hundreds of robots its discs and cell edges cover the field, and a grid of
millions of nodes resampled to 512 a side loses a plume a few nodes wide. A
field-view frame is:

- a strip of numbers: time, mass, the safe share, how many robots release;
- the field as a top-down image of the domain (or of ``render.window``);
  each pixel shows the node of largest |rho| among the nodes it covers, its
  sign kept (``aggregate``), so a plume one node wide keeps its peak; where a
  pixel covers no node (a window zoomed in past the grid) it is bilinear;
- a colour bar of rho: white to red, linear in CIELAB, while the field stays
  >= 0; the diverging blue-white-red table when it goes negative (overdose);
- a colour bar of the robots' release rate, grey (none) to green;
- overlays: Dirichlet and Robin segments along the edge, obstacles outlined
  with their influence ring, sources as crosses, sensors where they stay
  apart (moving or steered ones in a colour of their own), cell edges for at
  most 64 robots, robots as dots of a few pixels coloured by release, and a
  ring round a robot inside an obstacle.

Every pixel is computed by Taichi kernels on the run's arch; the frame is
the one thing read back (canvas.Canvas). docs/usage.md "The animation"
says how the colour range is chosen.
"""


import math
from dataclasses import dataclass

import numpy as np
import taichi as ti

from ..config import FIELD_VIEW_ROBOTS
from ..fields import from_numpy
from ..runtime import cache
from . import colormap as cm
from . import text as tx
from .canvas import Canvas, write_params
from .layout import FieldLayout, grid_step
from .map2d import cell_edge_distance, ink_key
from .raster import Frame, Scene
from .shading import BG, L_EDGE, L_OBSTACLE, L_RING, L_ROBOT, L_SENSOR, L_SOURCE, N_Z_LEVELS, FrameParams, lut_colour
from .view3d import line_alpha, pack

L_CELL = 0  # cell edges, under every other overlay
SENSOR_SPACING_PX = 8.0  # static sensors are drawn where neighbours are at least this far apart
MOST_SENSORS_DRAWN = 65536  # and never more (8 px apart that fills a 2048-pixel map)


@dataclass(frozen=True)
class FieldScene:
    """What stays the same in every frame of a field-view run (beside raster.Scene)."""

    norm: cm.Norm
    signed: bool  # the diverging table: some pixel of some frame is overdosed (field_scene)
    release_max: float  # the release bar's top [mass/s]
    window: tuple[float, float, float, float]


def dot_radius_px(lay: FieldLayout, n_robots: int, area: float) -> float:
    """A robot's dot: a fifth of the mean spacing on screen of the n_robots in
    the window's area, 1.5 to 4 ui pixels, so that a swarm leaves most of the
    field in view."""
    s = lay.map_box[4]
    spacing = s * math.sqrt(area / max(n_robots, 1))
    return float(np.clip(0.2 * spacing, 1.5 * lay.ui, 4.0 * lay.ui))


# --- kernels ------------------------------------------------------------------------

@ti.func
def node_span(a, b, outer_lo, outer_hi, n):
    """The node indices in [a, b) (node units), within 0 .. n - 1.

    Neighbouring pixels compute their shared end the same way, so each node
    falls in exactly one pixel. An end on the window's edge (outer_lo,
    outer_hi) is closed, with a tolerance of 1e-9 node, so the nodes on the
    window's edges (the domain's boundary nodes) belong to a pixel too.
    """
    lo = ti.max(0, ti.cast(ti.ceil(a), ti.i32))
    if outer_lo:
        lo = ti.max(0, ti.cast(ti.ceil(a - 1e-9), ti.i32))
    hi = ti.min(n - 1, ti.cast(ti.ceil(b), ti.i32) - 1)
    if outer_hi:
        hi = ti.min(n - 1, ti.cast(ti.floor(b + 1e-9), ti.i32))
    return lo, hi


@ti.func
def column_span(p, mw, fx0, fx1, kx, nx):
    """The node indices i of map column p: x in [fx0 + p kx, fx0 + (p + 1) kx), the last column to fx1."""
    bx = fx0 + (p + 1) * kx
    if p == mw - 1:
        bx = fx1
    return node_span(fx0 + p * kx, bx, p == 0, p == mw - 1, nx)


@ti.func
def row_span(q, mh, fy0, fy1, ky, ny):
    """The node indices j of map row q (from the top): y in [fy1 - (q + 1) ky, fy1 - q ky), the bottom row from fy0."""
    bot = fy1 - (q + 1) * ky
    if q == mh - 1:
        bot = fy0
    return node_span(bot, fy1 - q * ky, q == mh - 1, q == 0, ny)


@ti.func
def larger(v, w):
    """w where |w| > |v|, else v: the first of equal magnitudes stays."""
    out = v
    if ti.abs(w) > ti.abs(v):
        out = w
    return out


@ti.kernel
def aggregate(rho: ti.template(), b: ti.i32, parity: ti.i32, nx: ti.i32, ny: ti.i32, agg: ti.template(),
              mw: ti.i32, mh: ti.i32, fx0: ti.f64, fx1: ti.f64, fy0: ti.f64, fy1: ti.f64, kx: ti.f64, ky: ti.f64):
    """agg[p, q] = the value of largest |rho[b, parity]| among the nodes map pixel (p, q) covers.

    The window is [fx0, fx1] x [fy0, fy1] in node indices, kx and ky nodes a
    pixel: pixel p covers x in [fx0 + p kx, fx0 + (p + 1) kx) and pixel q
    (from the top) y in [fy1 - (q + 1) ky, fy1 - q ky); the last column
    reaches fx1 and the bottom row fy0, which the map's whole pixels may fall
    short of by less than a pixel (column_span, row_span). A pixel that
    covers no node (kx or ky < 1: a window zoomed in past the grid) takes the
    bilinear value at its centre. Where every pixel covers nodes,
    aggregate_rows then aggregate_columns give the same values
    (tests/test_fieldview.py) in one read of the field in memory order: this
    kernel reads a pixel's block, a few nodes of each of many rows.
    """
    for k in range(mw * mh):
        p = k // mh
        q = k % mh
        ax = fx0 + p * kx
        bx = fx0 + (p + 1) * kx
        top = fy1 - q * ky
        bot = fy1 - (q + 1) * ky
        i_lo, i_hi = column_span(p, mw, fx0, fx1, kx, nx)
        j_lo, j_hi = row_span(q, mh, fy0, fy1, ky, ny)
        v = ti.f64(0.0)
        if i_lo <= i_hi and j_lo <= j_hi:
            v = ti.cast(rho[b, parity, i_lo, j_lo], ti.f64)
            for i in range(i_lo, i_hi + 1):
                for j in range(j_lo, j_hi + 1):
                    v = larger(v, ti.cast(rho[b, parity, i, j], ti.f64))
        else:
            fx = ti.math.clamp(0.5 * (ax + bx), 0.0, nx - 1.0)
            fy = ti.math.clamp(0.5 * (top + bot), 0.0, ny - 1.0)
            i0 = ti.math.clamp(ti.cast(ti.floor(fx), ti.i32), 0, nx - 2)
            j0 = ti.math.clamp(ti.cast(ti.floor(fy), ti.i32), 0, ny - 2)
            tx_ = fx - i0
            ty_ = fy - j0
            v = ((1 - tx_) * ((1 - ty_) * rho[b, parity, i0, j0] + ty_ * rho[b, parity, i0, j0 + 1])
                 + tx_ * ((1 - ty_) * rho[b, parity, i0 + 1, j0] + ty_ * rho[b, parity, i0 + 1, j0 + 1]))
        agg[p, q] = ti.cast(v, ti.f32)


@ti.kernel
def aggregate_rows(rho: ti.template(), b: ti.i32, parity: ti.i32, ny: ti.i32, part: ti.template(), i0: ti.i32,
                   i1: ti.i32, mh: ti.i32, fy0: ti.f64, fy1: ti.f64, ky: ti.f64):
    """part[i - i0, q] = the value of largest |rho[b, parity, i, j]| over map row q's nodes j, i0 <= i < i1.

    aggregate's first pass where every pixel covers nodes: one thread a node
    row, read once in memory order, whatever the nodes per pixel.
    """
    for i in range(i0, i1):
        for q in range(mh):
            j_lo, j_hi = row_span(q, mh, fy0, fy1, ky, ny)
            v = ti.cast(rho[b, parity, i, j_lo], ti.f64)
            for j in range(j_lo + 1, j_hi + 1):
                v = larger(v, ti.cast(rho[b, parity, i, j], ti.f64))
            part[i - i0, q] = v


@ti.kernel
def aggregate_columns(part: ti.template(), i0: ti.i32, nx: ti.i32, agg: ti.template(), mw: ti.i32, mh: ti.i32,
                      fx0: ti.f64, fx1: ti.f64, kx: ti.f64):
    """agg[p, q] = the value of largest |part[i - i0, q]| over map column p's nodes i: the second pass."""
    for k in range(mw * mh):
        p = k // mh
        q = k % mh
        i_lo, i_hi = column_span(p, mw, fx0, fx1, kx, nx)
        v = part[i_lo - i0, q]
        for i in range(i_lo + 1, i_hi + 1):
            v = larger(v, part[i - i0, q])
        agg[p, q] = ti.cast(v, ti.f32)


@ti.func
def table_position(fp, v, sequential):
    """Concentration v -> the colour table's [-1, 1]: the norm, or with the
    sequential table norm's [0, 1] spread over the whole table."""
    s = fp.norm(v)
    if sequential:
        s = 2.0 * ti.max(s, 0.0) - 1.0
    return s


@ti.kernel
def shade_field(agg: ti.template(), mx: ti.i32, my: ti.i32, mw: ti.i32, mh: ti.i32, lut: ti.template(),
                sequential: ti.i32, ramp: ti.template(), rx0: ti.f64, rx1: ti.f64, ny0: ti.f64, ny1: ti.f64,
                frame_ink: ti.types.vector(3, ti.f32), frame: ti.template(), img: ti.template(), W: ti.i32,
                H: ti.i32):
    """The frame's base: the map's pixels from agg, the rho bar from the table,
    the release bar from ramp (rx1 <= rx0: none) and under it, rows [ny0, ny1],
    the swatch of u = 0, thin frames, white elsewhere.

    The release bar's level at height up in (0, 1] is release_level's of
    u = up x release_max: 1 + floor(up (n - 1)), at most n - 1."""
    fp = frame[None]
    n_ramp = ti.static(ramp.shape[0])
    for py in range(H):
        cbx0, cbx1, cby0, cby1 = fp.colourbar_x0, fp.colourbar_x1, fp.colourbar_y0, fp.colourbar_y1
        qy = py + 0.5
        bar_row = cby0 <= qy <= cby1
        bar_frame_row = cby0 - 1.5 <= qy <= cby1 + 1.5
        up = (cby1 - qy) / (cby1 - cby0)  # 0 at the bars' bottom, 1 at their top
        gy = py - my
        for px in range(W):
            c = ti.Vector([BG[0], BG[1], BG[2]], dt=ti.f32)
            gx = px - mx
            if 0 <= gx < mw and 0 <= gy < mh:
                c = lut_colour(lut, table_position(fp, ti.cast(agg[gx, gy], ti.f64), sequential))
            elif -2 <= gx < mw + 2 and -2 <= gy < mh + 2:
                c = frame_ink
            qx = px + 0.5
            if bar_row and cbx0 <= qx <= cbx1:
                c = lut_colour(lut, 2.0 * up - 1.0)
            elif bar_row and rx0 <= qx <= rx1:
                k = 1 + ti.math.clamp(ti.cast(ti.floor(up * (n_ramp - 1)), ti.i32), 0, n_ramp - 2)
                c = ti.Vector([ramp[k, 0], ramp[k, 1], ramp[k, 2]], dt=ti.f32)
            elif ny0 <= qy <= ny1 and rx0 <= qx <= rx1:
                c = ti.Vector([ramp[0, 0], ramp[0, 1], ramp[0, 2]], dt=ti.f32)
            elif bar_frame_row and (cbx0 - 1.5 <= qx <= cbx1 + 1.5 or rx0 - 1.5 <= qx <= rx1 + 1.5 and rx1 > rx0):
                c = frame_ink
            img[py, px] = pack(c)


@ti.kernel
def ink_cell_edges(rpos: ti.template(), n_robots: ti.i32, colour: ti.i32, half_width: ti.f64, ink: ti.template(),
                   frame: ti.template(), x0: ti.i32, x1: ti.i32, y0: ti.i32, y1: ti.i32):
    """The Voronoi cells' edges over the map pixels [x0, x1) x [y0, y1) (map2d.cell_edge_distance)."""
    fp = frame[None]
    for py in range(y0, y1):
        wy = fp.ly - (py + 0.5 - fp.map_y0) / fp.map_scale
        for px in range(x0, x1):
            wx = (px + 0.5 - fp.map_x0) / fp.map_scale
            bounded, d = cell_edge_distance(rpos, n_robots, wx, wy)
            if bounded:
                cov = 0.85 * line_alpha(d * fp.map_scale, half_width)
                if cov > 0.0:
                    ti.atomic_max(ink[py, px], ink_key(L_CELL, cov, colour))


# --- the renderer --------------------------------------------------------------------

class FieldRenderer(Canvas):
    """The field view's fields for one frame size and map size; draws Frames of a Scene."""

    def __init__(self, width: int, height: int, mw: int, mh: int):
        super().__init__(width, height)
        self.mw, self.mh = mw, mh
        self.view = ti.field(ti.f32, shape=(mw, mh))  # the aggregated pixels: what a frame keeps
        self.lut = ti.field(ti.f32, shape=(cm.N_LUT, 3))
        self._lut_signed = None
        self.ramp = ti.field(ti.f32, shape=(cm.N_RELEASE, 3))
        self.ramp.from_numpy((cm.release_ramp() / 255.0).astype(np.float32))
        self._src = {}
        self._parts = {}  # (node rows, map rows) -> aggregate_rows' output

    # aggregate_rows + aggregate_columns wherever every pixel covers nodes; False: aggregate in one pass
    # (the tests compare the two)
    two_pass = True

    # --- inputs ---------------------------------------------------------------------
    def resample(self, rho_field, b: int, parity: int, lay: FieldLayout) -> None:
        """The map's pixels straight from a Taichi field rho[b, parity, i, j]."""
        nx, ny = rho_field.shape[2], rho_field.shape[3]
        x0, x1, y0, y1 = lay.window
        s = lay.map_box[4]
        hx, hy = lay.Lx / (nx - 1), lay.Ly / (ny - 1)
        fx0, fx1, fy0, fy1 = x0 / hx, x1 / hx, y0 / hy, y1 / hy
        kx, ky = 1.0 / (s * hx), 1.0 / (s * hy)
        if kx < 1 or ky < 1 or not self.two_pass:
            aggregate(rho_field, b, parity, nx, ny, self.view, self.mw, self.mh, fx0, fx1, fy0, fy1, kx, ky)
            return
        # the node rows the map's columns cover: the first column's first to the last one's last (column_span)
        i0 = max(0, math.ceil(fx0 - 1e-9))
        i1 = min(nx, math.floor(fx1 + 1e-9) + 1)
        part = self._parts.get((i1 - i0, self.mh))
        if part is None:
            part = self._parts[(i1 - i0, self.mh)] = ti.field(ti.f64, shape=(i1 - i0, self.mh))
        aggregate_rows(rho_field, b, parity, ny, part, i0, i1, self.mh, fy0, fy1, ky)
        aggregate_columns(part, i0, nx, self.view, self.mw, self.mh, fx0, fx1, kx)

    def upload(self, rho: np.ndarray, lay: FieldLayout) -> None:
        """The map's pixels from a plain (nx, ny) array."""
        rho = np.asarray(rho, dtype=np.float64)
        if rho.ndim != 2 or rho.shape[0] < 2 or rho.shape[1] < 2:
            raise ValueError(f"the field must be (nx, ny) with nx, ny >= 2, got shape {rho.shape}")
        src = self._src.get(rho.shape)
        if src is None:
            src = self._src[rho.shape] = ti.field(ti.f64, shape=(1, 1) + rho.shape)
        from_numpy(src, rho[None, None])
        self.resample(src, 0, 0, lay)

    # --- drawing ----------------------------------------------------------------------
    def _set_params(self, lay: FieldLayout, norm: cm.Norm) -> None:
        key = (lay, norm)
        if key == self._params_key:
            return
        mx, my, _, _, s = lay.map_box
        x0, _, _, y1 = lay.window
        cbx0, cbx1, cby0, cby1 = lay.colourbar
        zero3 = [0.0, 0.0, 0.0]
        write_params(self.params, FrameParams(
            map_x0=mx - x0 * s, map_y0=my + (y1 - lay.Ly) * s, map_scale=s, lx=lay.Lx, ly=lay.Ly,
            voronoi_half_width=0.6 * lay.ui, colourbar_x0=cbx0, colourbar_x1=cbx1, colourbar_y0=cby0,
            colourbar_y1=cby1, logarithmic=int(norm.linthresh > 0), vmax=norm.vmax, linthresh=norm.linthresh,
            log_scale=norm.log_scale, right=zero3, up=zero3, forward=zero3, scale=0.0, origin_x=0.0, origin_y=0.0,
            centre_x=0.0, centre_y=0.0, z_half=0.0, depth_min=0.0, depth_max=1.0, back_walls=[0.0, 0.0],
            grid_step=grid_step(max(lay.window[1] - lay.window[0], lay.window[3] - lay.window[2])),
            z_levels=[0.0] * N_Z_LEVELS, n_z_levels=0, light=zero3, ambient=0.0, diffuse=0.0, mesh_lines=0))
        self._params_key = key

    def draw_image(self, scene, fs: FieldScene, frame, text: bool = True):
        """The frame as a Pillow RGB image; the map's pixels must be in self.view already."""
        lay = FieldLayout(self.W, self.H, scene.Lx, scene.Ly, fs.window, scene.title)
        self._set_params(lay, fs.norm)
        if self._lut_signed != fs.signed:
            table = cm.diverging(cm.N_LUT) if fs.signed else cm.sequential(cm.N_LUT)
            self.lut.from_numpy((table / 255.0).astype(np.float32))
            self._lut_signed = fs.signed
        key = (lay, fs, scene.title, text, len(frame.pos))
        if key != self._labels_key:
            rgba = (tx.field_label_layer(lay, scene, fs, len(frame.pos)) if text
                    else np.zeros((self.H, self.W, 4), dtype=np.uint8))
            self._set_label_layer(rgba)
            self._labels_key = key
        mx, my, mw, mh, _ = lay.map_box
        rx0, rx1 = lay.release_bar[:2] if len(frame.pos) else (0.0, 0.0)
        shade_field(self.view, mx, my, mw, mh, self.lut, int(not fs.signed), self.ramp, rx0, rx1, *lay.release_none,
                    [v / 255.0 for v in cm.INK["frame"]], self.params, self.img, self.W, self.H)
        pos = np.asarray(frame.pos, dtype=np.float64).reshape(-1, 2)
        box = (mx, mx + mw, my, my + mh)
        if 2 <= len(pos) <= FIELD_VIEW_ROBOTS:
            rpos, n_r = self._items("rpos", pos)
            ink_cell_edges(rpos, n_r, self._colour(cm.FIELD_INK["cell"]), 0.5 * lay.ui, self.ink, self.params, *box)
        self._ink(*self._overlays(lay, scene, fs, frame, pos), box)
        im = self._finish()
        if text:
            tx.field_annotate(im, lay, frame)
        return im

    def _overlays(self, lay: FieldLayout, scene, fs: FieldScene, frame, pos: np.ndarray):
        """Rows of ink_discs, ink_rings and ink_segments for one frame (world coordinates, pixel sizes)."""
        ui = lay.ui
        s = lay.map_box[4]
        discs, rings, segs = [], [], []
        for x0, y0, x1, y1, kind in scene.boundary_lines:
            segs.append(np.array([[x0, y0, x1, y1, 4.5 * ui, self._colour(cm.INK[kind]), L_EDGE, 0]]))
        q = scene.sensors if frame.sensors is None else frame.sensors
        moves = scene.sensor_moves
        if moves is None or len(moves) != len(q):
            moves = np.zeros(len(q), dtype=bool)
        area = (lay.window[1] - lay.window[0]) * (lay.window[3] - lay.window[2])
        if 0 < len(q) <= MOST_SENSORS_DRAWN:
            inside = lay.in_window(q)
            static, moving = q[inside & ~moves], q[inside & moves]
            if len(static) and s * math.sqrt(area / len(static)) >= SENSOR_SPACING_PX * ui:
                c = self._colour(cm.INK["sensor"])
                discs.append(np.column_stack([static, np.full((len(static), 5), (1.1 * ui, 0.0, c, c, L_SENSOR))]))
            if len(moving) and s * math.sqrt(area / len(moving)) >= 0.5 * SENSOR_SPACING_PX * ui:
                c, e = self._colour(cm.FIELD_INK["moving_sensor"]), self._colour(cm.FIELD_INK["robot_edge"])
                discs.append(np.column_stack([moving, np.full((len(moving), 5), (2.2 * ui, 0.7 * ui, c, e, L_SENSOR))]))
        black = self._colour(cm.INK["obstacle"])
        ring = self._colour(cm.INK["influence"])
        for k, o in enumerate(np.asarray(frame.obstacles).reshape(-1, 2)):
            rad = scene.obstacle_radius[k] if k < len(scene.obstacle_radius) else 0.0
            if rad * s >= 3 * ui:  # an outline the field shows through
                rings.append(np.array([[o[0], o[1], rad * s, 2.0 * ui, black, L_OBSTACLE, 0]]))
            else:  # too small to outline: a dot
                discs.append(np.array([[o[0], o[1], 3 * ui, 0.0, black, black, L_OBSTACLE]]))
            rings.append(np.array([[o[0], o[1], (rad + scene.influence) * s, 1.2 * ui, ring, L_RING, 12]]))
        # a source: four ticks around it, 4 to 9 pixels out, leaving the plume's peak in view
        src = self._colour(cm.INK["source"])
        a, b = 4.0 * ui / s, 9.0 * ui / s
        for p in np.asarray(frame.sources).reshape(-1, 2):
            for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                segs.append(np.array([[p[0] + a * dx, p[1] + a * dy, p[0] + b * dx, p[1] + b * dy, 1.6 * ui, src,
                                       L_SOURCE, 0]]))
        if len(pos):
            rad = dot_radius_px(lay, max(1, int(np.count_nonzero(lay.in_window(pos)))), area)
            ramp = [self._colour(c) for c in cm.release_ramp()]
            level = release_level(frame.release, fs.release_max, len(pos))
            edge = self._colour(cm.FIELD_INK["robot_edge"])
            fills = np.asarray(ramp, dtype=np.float64)[level]
            discs.append(np.column_stack([pos, np.full(len(pos), rad), np.full(len(pos), 0.8 * ui), fills,
                                          np.full(len(pos), edge), np.full(len(pos), L_ROBOT)]))
            if frame.inside is not None and np.any(frame.inside):
                hit = pos[np.asarray(frame.inside, dtype=bool)[:len(pos)]]
                c = self._colour(cm.FIELD_INK["inside"])
                rings.append(np.column_stack([hit, np.full((len(hit), 5), (rad + 2.5 * ui, 2.0 * ui, c, L_ROBOT, 0))]))
        return tuple(np.vstack(rows) if rows else np.zeros((0, self.COLUMNS[name]))
                     for name, rows in (("discs", discs), ("rings", rings), ("segs", segs)))


def release_level(release, release_max: float, n: int) -> np.ndarray:
    """(n,) index into the release ramp: 0 for none, the top for release_max."""
    if release is None or not release_max > 0:
        return np.zeros(n, dtype=np.int64)
    u = np.clip(np.nan_to_num(np.asarray(release, dtype=np.float64)[:n]) / release_max, 0.0, 1.0)
    # a robot that releases at all is off the grey of none: levels 1 .. N - 1 for u in (0, max]
    level = 1 + np.minimum((u * (cm.N_RELEASE - 1)).astype(np.int64), cm.N_RELEASE - 2)
    return np.where(u > 0, level, 0)


def window_of(sc) -> tuple[float, float, float, float]:
    """render.window, or the whole domain."""
    w = sc.render.window
    return tuple(float(v) for v in w) if w else (0.0, sc.grid.Lx, 0.0, sc.grid.Ly)


def layout_of(sc) -> FieldLayout:
    """The field view's layout of a scenario (config's validation has checked that its map fits)."""
    return FieldLayout(sc.render.width, sc.render.height, sc.grid.Lx, sc.grid.Ly, window_of(sc), sc.name)


def get_renderer(lay: FieldLayout) -> FieldRenderer:
    """One FieldRenderer (and one compilation of its kernels) per frame and map size,
    for this Taichi runtime (runtime.cache)."""
    renderers = cache("field_renderers")
    _, _, mw, mh, _ = lay.map_box
    key = (lay.width, lay.height, mw, mh)
    if key not in renderers:
        renderers[key] = FieldRenderer(lay.width, lay.height, mw, mh)
    return renderers[key]


def field_scene(sc, views, release_max: float) -> FieldScene:
    """The run's fixed colour range and tables, from the frames' aggregated pixels."""
    norm = cm.percentile_norm(sc, views)
    low = min((float(np.min(v)) for v in views), default=0.0)
    # overdosed as the model says (below the safe band's floor, docs/model.md), where the band reaches below 0
    floor = sc.sensors.safe_min if sc.sensors.safe_min < 0 else -cm.SIGNED_FRACTION * norm.vmax
    return FieldScene(norm=norm, signed=low < floor,
                      release_max=cm.nice_ceil(release_max) if 0 < release_max < math.inf else 0.0,
                      window=window_of(sc))


def render_frame(data: dict, sc, fs: FieldScene | None = None, text: bool = True) -> np.ndarray:
    """A field-view frame from plain arrays (as raster.render_frame for the paper's view).

    data: rho (nx, ny); optional pos (n_robots, 2), release (n_robots,),
    inside (n_robots,) bool, obstacles (n_ob, 2), sources (n_src, 2),
    sensors (n_s, 2), t, mass, safe_fraction.
    fs: the colour range and tables; default field_scene of this one frame.
    Returns (height, width, 3) uint8.
    """
    lay = layout_of(sc)
    rnd = get_renderer(lay)
    rnd.upload(data["rho"], lay)
    pos = np.asarray(data.get("pos", np.zeros((0, 2))), dtype=np.float64).reshape(-1, 2)
    release = data.get("release")
    if fs is None:
        top = float(np.max(release)) if release is not None and len(release) else 0.0
        fs = field_scene(sc, [rnd.view.to_numpy()], top)
    scene = Scene.from_scenario(sc, fs.norm, sensors=data.get("sensors"))
    frame = Frame(t=float(data.get("t", 0.0)), pos=pos,
                  obstacles=np.asarray(data.get("obstacles", np.zeros((0, 2)))).reshape(-1, 2),
                  sources=np.asarray(data.get("sources", np.zeros((0, 2)))).reshape(-1, 2),
                  mass=data.get("mass"), safe_fraction=data.get("safe_fraction"),
                  release=None if release is None else np.asarray(release, dtype=np.float64),
                  inside=None if data.get("inside") is None else np.asarray(data["inside"], dtype=bool))
    return np.asarray(rnd.draw_image(scene, fs, frame, text=text))


__all__ = ["FieldLayout", "FieldScene", "FieldRenderer", "aggregate", "shade_field", "ink_cell_edges",
           "get_renderer", "layout_of", "window_of", "field_scene", "release_level", "dot_radius_px", "render_frame"]
