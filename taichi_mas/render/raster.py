"""Offscreen frames drawn by Taichi kernels: a shaded height field and a top view.

A frame is ``width x height`` RGB: a header line of numbers, the 3D view of
rho(x, y, t) on the left (the paper's left panels) and the top view on the
right (field colours, sensors, Voronoi boundaries, robots with their trails,
obstacles with their influence circle, sources). No window, no OpenGL/Vulkan:
every pixel is computed by Taichi kernels (view3d.py, map2d.py), on any Taichi arch.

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
4. Overlays: ``ink_discs``, ``ink_rings`` and ``ink_segments`` keep, per
   pixel, the atomic max of ``layer << 24 | coverage << 16 | colour`` (again
   order-free);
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
from ..boundary import segment_lines
from ..fields import fill, from_numpy
from ..layouts import sensor_positions
from ..mobile import group_of
from ..runtime import cache, llvm_backend
from .layout import Layout, grid_step, robot_radius_px, z_ticks
from .canvas import Canvas, write_params
from .map2d import normalise_view, shade_map
from .shading import (AMBIENT, DIFFUSE, L_EDGE, L_HALO, L_OBSTACLE, L_PATH, L_RING, L_ROBOT, L_SENSOR, L_SOURCE,
                      L_TRAIL, MESH_MAX, N_Z_LEVELS, ZMAX_SHIFT, FrameParams)
from .view3d import (DEPTH, KEY64, NONE32, TRIANGLE, draw_backdrop, max_abs, mesh_nodes, mesh_normals, raster_mesh,
                     resample_field, shade_view3d)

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
    boundary_lines: list = field(default_factory=list)  # (x0, y0, x1, y1, type) per boundary segment
    sensor_moves: np.ndarray | None = None  # (n_sensors,) bool: moving or steered (the field view draws them apart)

    @classmethod
    def from_scenario(cls, sc, norm: cm.Norm, sensors=None):
        return cls(Lx=sc.grid.Lx, Ly=sc.grid.Ly, norm=norm,
                   sensors=sensor_positions(sc) if sensors is None else np.asarray(sensors).reshape(-1, 2),
                   sensor_moves=group_of(sc) >= 0,
                   obstacle_radius=np.array([o.radius for o in sc.obstacles], dtype=np.float64),
                   influence=sc.avoidance.rho_0,
                   obstacle_paths=[np.asarray(o.waypoints, dtype=np.float64).reshape(-1, 2) for o in sc.obstacles],
                   title=sc.name, boundary_lines=segment_lines(sc))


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
    sensors: np.ndarray | None = None  # (n_sensors, 2) where moving sensors are now; None: the scene's
    mass: float | None = None  # the field view's strip: the series row's mass
    release: np.ndarray | None = None  # (n_robots,) release rates u_i of that row [mass/s]
    inside: np.ndarray | None = None  # (n_robots,) bool: robot inside an obstacle (distance < 0)


class Renderer(Canvas):
    """The paper's view (render.view = "paper"): the fields of one frame size
    and one view size; draws Frames of a Scene."""

    def __init__(self, width: int, height: int, nvx: int, nvy: int, key64: bool | None = None):
        if nvx < 2 or nvy < 2:
            raise ValueError(f"the field view needs at least 2 x 2 nodes, got {nvx} x {nvy} "
                             "(render.max_view must be >= 2)")
        super().__init__(width, height)
        self.nvx, self.nvy = nvx, nvy
        self.mx, self.my = min(nvx, MESH_MAX), min(nvy, MESH_MAX)
        self.view = ti.field(ti.f32, shape=(nvx, nvy))
        self.view_s = ti.field(ti.f32, shape=(nvx, nvy))
        self.backdrop = ti.field(ti.u32, shape=(height, width))
        # the depth buffer: 64-bit keys where the backend has 64-bit atomics,
        # else a depth and a triangle buffer of 32 bits (view3d.raster_mesh)
        self.key64 = llvm_backend() if key64 is None else key64  # key64=False: the SPIR-V path, on any backend
        self.zkey = ti.field(ti.i64 if self.key64 else ti.i32, shape=(height, width))
        self.ztri = ti.field(ti.i32, shape=(1, 1) if self.key64 else (height, width))
        # the kernels that read these buffers reset them, so they are filled once
        fill(self.zkey, (1 << ZMAX_SHIFT) if self.key64 else NONE32)
        fill(self.ztri, NONE32)
        self.mesh_h = ti.field(ti.f32, shape=(self.mx, self.my))
        self.mesh_s = ti.field(ti.f32, shape=(self.mx, self.my, 3))
        self.mesh_n = ti.field(ti.f32, shape=(self.mx, self.my, 3))
        self.lut = ti.field(ti.f32, shape=(cm.N_LUT, 3))
        self.lut.from_numpy((cm.diverging(cm.N_LUT) / 255.0).astype(np.float32))
        self.max_out = ti.field(ti.f64, shape=(1,))
        self.row_max = ti.field(ti.f64, shape=(nvx,))
        self._src = {}

    # --- inputs ---------------------------------------------------------------------
    def upload(self, rho: np.ndarray) -> None:
        """The field as a plain (nx, ny) array, resampled onto the view."""
        rho = np.asarray(rho, dtype=np.float64)
        if rho.ndim != 2 or rho.shape[0] < 2 or rho.shape[1] < 2:
            raise ValueError(f"the field must be (nx, ny) with nx, ny >= 2, got shape {rho.shape}")
        if rho.shape == (self.nvx, self.nvy):
            from_numpy(self.view, rho.astype(np.float32))
            return
        src = self._src.get(rho.shape)
        if src is None:
            src = self._src[rho.shape] = ti.field(ti.f64, shape=(1, 1) + rho.shape)
        from_numpy(src, rho[None, None])
        resample_field(src, 0, 0, rho.shape[0], rho.shape[1], self.view, self.nvx, self.nvy)

    def resample(self, rho_field, b: int, parity: int) -> None:
        """The field straight from a Taichi field rho[b, parity, i, j]."""
        resample_field(rho_field, b, parity, rho_field.shape[2], rho_field.shape[3], self.view, self.nvx, self.nvy)

    def view_max_abs(self) -> float:
        max_abs(self.view, self.nvx, self.nvy, self.row_max, self.max_out)
        return float(self.max_out.to_numpy()[0])

    # --- drawing ----------------------------------------------------------------------
    def _set_params(self, lay: Layout, norm: cm.Norm) -> None:
        """self.params, what every kernel of a frame reads, for this layout and colour range."""
        key = (lay, norm, self.mesh_lines, self.ambient, self.diffuse)
        if key == self._params_key:
            return
        mx0, my0, s = lay.map_rect
        r, u, f = lay.camera()
        s3, ox, oy, dmin, dmax = lay.view3d
        cbx0, cbx1, cby0, cby1 = lay.colourbar
        zt = [lay.z_half * float(norm(v)) for v in z_ticks(norm)][:N_Z_LEVELS]
        # mesh lines where a cell spans at least 5 pixels on screen
        lines = s3 * min(lay.Lx / (self.mx - 1), lay.Ly / (self.my - 1)) >= 5.0 and self.mesh_lines
        write_params(self.params, FrameParams(
            map_x0=mx0, map_y0=my0, map_scale=s, lx=lay.Lx, ly=lay.Ly, voronoi_half_width=0.6 * lay.ui,
            colourbar_x0=cbx0, colourbar_x1=cbx1, colourbar_y0=cby0, colourbar_y1=cby1,
            logarithmic=int(norm.linthresh > 0), vmax=norm.vmax, linthresh=norm.linthresh, log_scale=norm.log_scale,
            right=r, up=u, forward=f, scale=s3, origin_x=ox, origin_y=oy, centre_x=lay.Lx / 2, centre_y=lay.Ly / 2,
            z_half=lay.z_half, depth_min=dmin, depth_max=dmax, back_walls=lay.back_walls(),
            grid_step=grid_step(max(lay.Lx, lay.Ly)),
            z_levels=zt + [0.0] * (N_Z_LEVELS - len(zt)), n_z_levels=len(zt),
            light=lay.light(), ambient=self.ambient, diffuse=self.diffuse, mesh_lines=int(lines)))
        self._params_key = key

    # drawing options (tests switch them off to see bare colours)
    mesh_lines = True
    ambient, diffuse = AMBIENT, DIFFUSE  # Lambert: shade = ambient + diffuse max(0, n . light)

    def draw(self, scene: Scene, frame: Frame, text: bool = True) -> np.ndarray:
        """The frame as (height, width, 3) uint8; the field must be in the view already."""
        return np.asarray(self.draw_image(scene, frame, text))

    def draw_image(self, scene: Scene, frame: Frame, text: bool = True):
        """The frame as a Pillow RGB image (what the GIF writer quantises)."""
        lay = Layout(self.W, self.H, scene.Lx, scene.Ly)
        self._set_params(lay, scene.norm)
        self._set_labels(lay, scene, text)
        H = self.H
        x0, x1, _, _ = lay.left
        normalise_view(self.view, self.view_s, self.nvx, self.nvy, self.params)
        mesh_nodes(self.view_s, self.nvx, self.nvy, self.mesh_h, self.mesh_s, self.mx, self.my, self.params)
        mesh_normals(self.mesh_h, self.mesh_n, self.mx, self.my, self.params)
        for stage in ((KEY64,) if self.key64 else (DEPTH, TRIANGLE)):
            raster_mesh(self.mesh_s, self.mx, self.my, self.zkey, self.ztri, self.params, x0, x1, 0, H, stage)
        shade_view3d(self.zkey, self.ztri, self.mesh_s, self.mesh_h, self.mesh_n, self.mx, self.my, self.lut,
                     self.params, self.backdrop, self.img, x0, x1, 0, H)
        pos = np.asarray(frame.pos, dtype=np.float64).reshape(-1, 2)
        rpos, n_r = self._items("rpos", pos)
        rx0, rx1, _, _ = lay.right
        shade_map(self.view_s, self.nvx, self.nvy, rpos, n_r, self.lut,
                  [v / 255.0 for v in cm.INK["voronoi"]], [v / 255.0 for v in cm.INK["frame"]],
                  self.params, self.img, rx0, rx1, 0, H)
        self._ink(*self._overlays(lay, scene, frame, pos), lay.right)
        im = self._finish()
        if text:
            tx.annotate(im, lay, frame)
        return im

    def _set_labels(self, lay: Layout, scene: Scene, text: bool) -> None:
        """The text that is the same in every frame, drawn once by Pillow and blended by ``composite``."""
        key = (lay, scene.norm, scene.title, text)
        if key == self._labels_key:
            return
        draw_backdrop(self.params, self.backdrop, lay.left[0], lay.left[1], 0, self.H)
        if text:
            rgba = tx.label_layer(lay, scene, z_ticks(scene.norm), grid_step(max(scene.Lx, scene.Ly)))
        else:
            rgba = np.zeros((self.H, self.W, 4), dtype=np.uint8)
        self._set_label_layer(rgba)
        self._labels_key = key

    def _overlays(self, lay: Layout, scene: Scene, frame: Frame, pos: np.ndarray):
        """Rows of ink_discs, ink_rings and ink_segments for one frame (world coordinates, pixel sizes)."""
        ui = lay.ui
        s = lay.map_rect[2]
        discs, rings, segs = [], [], []
        for x0, y0, x1, y1, kind in scene.boundary_lines:  # a coloured edge over the nodes a segment holds
            segs.append(np.array([[x0, y0, x1, y1, 4.5 * ui, self._colour(cm.INK[kind]), L_EDGE, 0]]))
        q = scene.sensors if frame.sensors is None else frame.sensors
        # sensors only where they stay apart on screen
        if len(q) and s * math.sqrt(scene.Lx * scene.Ly / len(q)) >= 4.0:
            c = self._colour(cm.INK["sensor"])
            discs.append(np.column_stack([q, np.full((len(q), 5), (1.25 * ui, 0.0, c, c, L_SENSOR))]))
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
            discs.append(np.array([[o[0], o[1], max(rad * s, 4.5 * ui), 0.0, black, black, L_OBSTACLE]]))
            rings.append(np.array([[o[0], o[1], (rad + scene.influence) * s, 1.3 * ui, ring, L_RING, 12]]))
        src = self._colour(cm.INK["source"])
        arm = 6.0 * ui / s
        for p in np.asarray(frame.sources).reshape(-1, 2):
            segs.append(np.array([[p[0] - arm, p[1] - arm, p[0] + arm, p[1] + arm, 2.4 * ui, src, L_SOURCE, 0],
                                  [p[0] - arm, p[1] + arm, p[0] + arm, p[1] - arm, 2.4 * ui, src, L_SOURCE, 0]]))
        dark = self._colour(cm.INK["black"])
        for r, p in enumerate(pos):
            c = self._colour(cm.robot_colour(r))
            discs.append(np.array([[p[0], p[1], robot_radius_px(lay, len(pos)), 1.4 * ui, c, dark, L_ROBOT]]))
        return tuple(np.vstack(rows) if rows else np.zeros((0, self.COLUMNS[name]))
                     for name, rows in (("discs", discs), ("rings", rings), ("segs", segs)))


def get_renderer(width: int, height: int, nvx: int, nvy: int) -> Renderer:
    """One Renderer (and one compilation of its kernels) per frame and view size,
    for this Taichi runtime (runtime.cache: a re-initialised Taichi frees every field)."""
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
