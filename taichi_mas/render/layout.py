"""The geometry of a frame (NumPy, once per frame size): the paper view's
panel boxes, 3D projection and colour bar (Layout); the field view's map,
bars and strip (FieldLayout); grid and tick steps, the robots' size. No
Taichi: config's validation lays a field view out before a run."""

import math
from dataclasses import dataclass

import numpy as np

from . import colormap as cm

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


@dataclass(frozen=True)
class FieldLayout:
    """Where everything goes in a width x height field-view frame of the
    window (x0, x1, y0, y1) of an Lx x Ly domain."""

    width: int
    height: int
    Lx: float
    Ly: float
    window: tuple[float, float, float, float]
    title: str = ""  # the scenario's name, at the strip's left

    def in_window(self, xy) -> np.ndarray:
        """(n,) bool: which of the world points (n, 2) lie in the window, its edges included."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        x0, x1, y0, y1 = self.window
        return (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)

    @property
    def ui(self) -> float:
        """Pixel scale of markers and text: 1 at a 512-pixel frame side."""
        return max(0.45, min(self.width, self.height) / 512)

    @property
    def header(self) -> int:
        return max(18, round(0.06 * self.height))

    @property
    def map_box(self) -> tuple[int, int, int, int, float]:
        """(x, y of the top-left pixel, width, height [px], pixels per world unit) of the map.

        Pixel (p, q) of the map covers world x in x0 + [p, p + 1) / s and
        y in y1 - [q + 1, q) / s: one scale on both axes, so the window keeps
        its shape. The whole pixels may fall short of x1 and y0 by less than a
        pixel; the last column and the bottom row take those nodes too
        (aggregate).
        """
        x0, x1, y0, y1 = self.window
        s = min(self.width_scale, self.height_scale)
        mw, mh = max(2, int(s * (x1 - x0))), max(2, int(s * (y1 - y0)))
        (left, aw), (top, ah) = self._room
        return int(left + (aw - mw) // 2), int(top + (ah - mh) // 2), mw, mh, s

    @property
    def _room(self):
        """((left margin, width), (top margin, height)) [px] the map may take."""
        ui = self.ui
        left, right, top, bottom = 52 * ui, 200 * ui, self.header + 24 * ui, 38 * ui
        return (left, self.width - left - right), (top, self.height - top - bottom)

    @property
    def width_scale(self) -> float:
        """Pixels per world unit that fit the window's width into the map's room."""
        return self._room[0][1] / (self.window[1] - self.window[0])

    @property
    def height_scale(self) -> float:
        return self._room[1][1] / (self.window[3] - self.window[2])

    def to_px(self, xy) -> np.ndarray:
        """World (..., 2) -> pixel (..., 2) (the kernels' mapping, FrameParams.map_px)."""
        mx, my, _, _, s = self.map_box
        x0, _, _, y1 = self.window
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack([mx + (xy[..., 0] - x0) * s, my + (y1 - xy[..., 1]) * s], -1)

    @property
    def colourbar(self) -> tuple[float, float, float, float]:
        """The rho bar's box [px]."""
        mx, my, mw, mh, _ = self.map_box
        x0 = mx + mw + 22 * self.ui
        return x0, x0 + 14 * self.ui, float(my), float(my + mh)

    @property
    def release_bar(self) -> tuple[float, float, float, float]:
        """The release bar's box [px]: u in (0, release_max], bottom to top."""
        cx0, cx1, cy0, cy1 = self.colourbar
        x0 = cx1 + 80 * self.ui
        return x0, x0 + 14 * self.ui, cy0, cy1

    @property
    def release_none(self) -> tuple[float, float]:
        """The rows [px] of the grey swatch under the release bar: u = 0."""
        cy1 = self.colourbar[3]
        return cy1 + 8 * self.ui, cy1 + 18 * self.ui


MIN_MAP_PX = 32  # the smallest map side a field-view frame may leave (config's validation)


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


def robot_radius_px(lay: Layout, n_robots: int) -> float:
    """Big enough for a number inside while there are few robots; smaller for swarms."""
    base = 8.5 * lay.ui
    return base if n_robots <= 16 else max(2.5 * lay.ui, base * math.sqrt(16 / n_robots))
