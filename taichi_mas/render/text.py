"""Numbers and labels on a frame, written with Pillow (which imageio brings).

The kernels draw every pixel of the picture; text is the one thing left to
Pillow: the header (time, sum of readings, safe share), the axis ticks of both
views, the colour bar's ticks and the robot numbers.
"""

from __future__ import annotations

import functools
import importlib.util
import math
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from .colormap import INK, robot_colour
from .layout import grid_step, robot_radius_px

TEXT = (30, 30, 30)
MUTED = (90, 90, 90)


@functools.lru_cache(maxsize=32)
def font(size: int):
    """DejaVu Sans (shipped with matplotlib; it has Greek letters), else Pillow's own font."""
    size = max(6, int(round(size)))
    spec = importlib.util.find_spec("matplotlib")
    if spec and spec.origin:
        path = Path(spec.origin).parent / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf"
        if path.exists():
            return ImageFont.truetype(str(path), size)
    return ImageFont.load_default(size)


def fmt(v: float) -> str:
    """A concentration for a tick label: short, and 0 as 0."""
    if v == 0:
        return "0"
    a = abs(v)
    if 1e-3 <= a < 1e4:
        s = f"{v:.3g}"
    else:
        s = f"{v:.1e}"
    return s


def annotate(im: Image.Image, lay, frame) -> None:
    """What changes from frame to frame, drawn on the RGB image: the header numbers, robot numbers."""
    d = ImageDraw.Draw(im)
    ui = lay.ui
    parts = [f"t = {frame.t:6.3f} s"]
    if frame.sensor_sum is not None:
        parts.append(f"sum of readings = {frame.sensor_sum:.4g}")
    if frame.safe_fraction is not None:
        parts.append(f"safe sensors = {100 * frame.safe_fraction:5.1f} %")
    d.text((lay.width / 2, lay.header / 2), "      ".join(parts), fill=TEXT, font=font(15 * ui), anchor="mm")
    pos = np.asarray(frame.pos).reshape(-1, 2)
    rad = robot_radius_px(lay, len(pos))
    if len(pos) and rad >= 5:
        f = font(max(7.0, 1.25 * rad if len(pos) < 10 else 1.0 * rad))
        for r, p in enumerate(lay.to_px(pos)):
            c = robot_colour(r)
            lum = 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
            d.text((p[0], p[1] + 0.5), str(r + 1), fill=(0, 0, 0) if lum > 110 else (255, 255, 255),
                   font=f, anchor="mm")


def label_layer(lay, scene, ticks, grid: float) -> np.ndarray:
    """(H, W, 4) RGBA, transparent but for the text that every frame shares (axes, ticks, titles)."""
    im = Image.new("RGBA", (lay.width, lay.height), (0, 0, 0, 0))
    d = ImageDraw.Draw(im)
    ui = lay.ui
    big, small = font(15 * ui), font(11.5 * ui)
    hh = lay.header
    if scene.title:
        d.text((6 * ui, hh / 2), scene.title, fill=MUTED + (255,), font=small, anchor="lm")
    d.line([(0, hh - 1), (lay.width, hh - 1)], fill=(200, 200, 200, 255), width=1)

    mx0, my0, s = lay.map_rect
    x_end, y_end = mx0 + s * scene.Lx, my0 + s * scene.Ly
    for v in _ticks(scene.Lx, grid):
        d.text((mx0 + v * s, y_end + 4 * ui), f"{v:g}", fill=MUTED + (255,), font=small, anchor="mt")
    for v in _ticks(scene.Ly, grid):
        d.text((mx0 - 5 * ui, my0 + (scene.Ly - v) * s), f"{v:g}", fill=MUTED + (255,), font=small, anchor="rm")
    d.text((0.5 * (mx0 + x_end), y_end + 18 * ui), "x", fill=TEXT + (255,), font=small, anchor="mt")
    d.text((mx0 - 30 * ui, 0.5 * (my0 + y_end)), "y", fill=TEXT + (255,), font=small, anchor="rm")

    cx0, cx1, cy0, cy1 = lay.colourbar
    for v in ticks:
        y = cy0 + 0.5 * (1 - float(scene.norm(v))) * (cy1 - cy0)
        d.line([(cx1 + 1, y), (cx1 + 4 * ui, y)], fill=MUTED + (255,), width=1)
        d.text((cx1 + 6 * ui, y), fmt(v), fill=MUTED + (255,), font=small, anchor="lm")
    d.text((0.5 * (cx0 + cx1), cy0 - 4 * ui), "\u03c1", fill=TEXT + (255,), font=big, anchor="mb")
    _segment_key(d, scene, x_end, my0 - 3 * ui, small, ui)
    _label_3d(d, lay, scene, ticks, grid, small, big)
    return np.asarray(im)


def field_annotate(im: Image.Image, lay, frame) -> None:
    """The field view's strip: time, mass, the safe share and how many robots release."""
    d = ImageDraw.Draw(im)
    ui = lay.ui
    parts = [f"t = {frame.t:.3f} s"]
    if frame.mass is not None:
        parts.append(f"mass = {frame.mass:.4g}")
    if frame.safe_fraction is not None:
        parts.append(f"safe sensors = {100 * frame.safe_fraction:.1f} %")
    pos = np.asarray(frame.pos, dtype=np.float64).reshape(-1, 2)
    seen = lay.in_window(pos)
    whole = tuple(lay.window) == (0.0, lay.Lx, 0.0, lay.Ly)
    where = "" if whole else " in view"  # a window: the robots it shows
    if seen.any() and frame.release is not None:
        k = int(np.count_nonzero((np.nan_to_num(np.asarray(frame.release)[:len(pos)]) > 0) & seen))
        parts.append(f"releasing: {k} of {int(seen.sum())} robots{where}")
    if frame.inside is not None and np.any(np.asarray(frame.inside)[:len(pos)] & seen):
        parts.append(f"inside an obstacle: {int(np.count_nonzero(np.asarray(frame.inside)[:len(pos)] & seen))}")
    f = font(12 * ui)
    text = "    ".join(parts)
    # right-aligned, but never over the title (the label layer's) at the left
    title_end = 6 * ui + d.textlength(lay.title, font=font(10.5 * ui)) + 24 * ui
    x = max(title_end, lay.width - 8 * ui - d.textlength(text, font=f))
    d.text((x, lay.header / 2), text, fill=TEXT, font=f, anchor="lm")


def field_label_layer(lay, scene, fs, n_robots: int) -> np.ndarray:
    """(H, W, 4) RGBA: the field view's text that every frame shares (title, ticks, bars, key)."""
    im = Image.new("RGBA", (lay.width, lay.height), (0, 0, 0, 0))
    d = ImageDraw.Draw(im)
    ui = lay.ui
    small = font(10.5 * ui)
    hh = lay.header
    if scene.title:
        d.text((6 * ui, hh / 2), scene.title, fill=MUTED + (255,), font=small, anchor="lm")
    d.line([(0, hh - 1), (lay.width, hh - 1)], fill=(200, 200, 200, 255), width=1)
    mx, my, mw, mh, s = lay.map_box
    x0, x1, y0, y1 = lay.window
    step = grid_step(max(x1 - x0, y1 - y0))
    for v in _ticks_in(x0, x1, step):
        px = mx + (v - x0) * s
        d.line([(px, my + mh + 2), (px, my + mh + 2 + 3 * ui)], fill=MUTED + (255,), width=1)
        d.text((px, my + mh + 5 * ui), f"{v:g}", fill=MUTED + (255,), font=small, anchor="mt")
    for v in _ticks_in(y0, y1, step):
        py = my + (y1 - v) * s
        d.line([(mx - 2 - 3 * ui, py), (mx - 2, py)], fill=MUTED + (255,), width=1)
        d.text((mx - 6 * ui, py), f"{v:g}", fill=MUTED + (255,), font=small, anchor="rm")
    d.text((mx + mw / 2, my + mh + 19 * ui), "x", fill=TEXT + (255,), font=small, anchor="mt")
    d.text((mx - 36 * ui, my + mh / 2), "y", fill=TEXT + (255,), font=small, anchor="rm")
    cx0, cx1, cy0, cy1 = lay.colourbar
    norm = fs.norm
    ticks = [v for v in ([-norm.vmax, -norm.linthresh] if fs.signed else []) + [0.0, norm.linthresh, norm.vmax]
             if 0 < norm.linthresh < norm.vmax or v in (0.0, norm.vmax, -norm.vmax)]
    for v in sorted(set(ticks)):
        sv = float(norm(v))
        up = (sv + 1) / 2 if fs.signed else max(sv, 0.0)
        y = cy1 - up * (cy1 - cy0)
        d.line([(cx1 + 1, y), (cx1 + 4 * ui, y)], fill=MUTED + (255,), width=1)
        d.text((cx1 + 6 * ui, y), fmt(v), fill=MUTED + (255,), font=small, anchor="lm")
    d.text((cx0, cy0 - 7 * ui), "\u03c1, concentration", fill=TEXT + (255,), font=small, anchor="lb")
    if n_robots:
        rx0, rx1, ry0, ry1 = lay.release_bar
        top = fs.release_max
        for v in ((0.0, 0.5 * top, top) if top > 0 else (0.0,)):
            y = ry1 - (v / top if top > 0 else 0.0) * (ry1 - ry0)
            d.line([(rx1 + 1, y), (rx1 + 4 * ui, y)], fill=MUTED + (255,), width=1)
            d.text((rx1 + 6 * ui, y), fmt(v), fill=MUTED + (255,), font=small, anchor="lm")
        d.text((rx0, ry0 - 7 * ui), "release, mass/s", fill=TEXT + (255,), font=small, anchor="lb")
        n0, n1 = lay.release_none
        d.text((rx1 + 6 * ui, 0.5 * (n0 + n1)), "none", fill=MUTED + (255,), font=small, anchor="lm")
    _segment_key(d, scene, mx + mw, my - 3 * ui, small, ui)
    return np.asarray(im)


def _ticks_in(a: float, b: float, step: float) -> list[float]:
    k0, k1 = math.ceil(a / step - 1e-9), math.floor(b / step + 1e-9)
    return [round(k * step, 10) for k in range(k0, k1 + 1)]


def _segment_key(d: ImageDraw.ImageDraw, scene, x, y, f, ui) -> None:
    """Above the top view's right end, the key of the coloured edges: one
    entry per boundary segment type the run has (none without segments)."""
    x = float(x)
    for kind in ("robin", "dirichlet"):
        if any(line[4] == kind for line in scene.boundary_lines):
            label = f"{kind.capitalize()} segment"
            d.text((x, y), label, fill=INK[kind] + (255,), font=f, anchor="rb")
            x -= d.textlength(label, font=f) + 6 * ui
            d.line([(x - 14 * ui, y - 4 * ui), (x - 2 * ui, y - 4 * ui)], fill=INK[kind] + (255,),
                   width=max(1, round(4.5 * ui)))
            x -= 22 * ui


def _ticks(L: float, step: float) -> list[float]:
    n = int(math.floor(L / step + 1e-9))
    return [round(k * step, 10) for k in range(n + 1)]


def _label_3d(d: ImageDraw.ImageDraw, lay, scene, ticks, grid, small, big) -> None:
    Lx, Ly, zh = scene.Lx, scene.Ly, lay.z_half
    _, _, f = lay.camera()
    centre = lay.project([Lx / 2, Ly / 2, -zh])
    # the floor corner nearest the viewer, and the two floor edges from it
    corners = [(x, y) for x in (0.0, Lx) for y in (0.0, Ly)]
    front = min(corners, key=lambda c: (np.array([c[0] - Lx / 2, c[1] - Ly / 2, -zh]) @ f))
    # the z ticks go on the leftmost vertical edge; a floor tick at its foot would collide
    left = min(corners, key=lambda c: lay.project([c[0], c[1], 0.0])[0])
    for axis, L in ((0, Lx), (1, Ly)):
        other = front[1 - axis]
        for v in _ticks(L, grid):
            w = [0.0, 0.0, -zh]
            w[axis], w[1 - axis] = v, other
            if abs(w[0] - left[0]) < 1e-12 and abs(w[1] - left[1]) < 1e-12:
                continue
            p = lay.project(w)
            out = p - centre
            out = out / (np.linalg.norm(out) + 1e-9)
            q = p + out * 11 * lay.ui
            d.text((q[0], q[1]), f"{v:g}", fill=MUTED + (255,), font=small, anchor="mm")
        w = [0.0, 0.0, -zh]
        w[axis], w[1 - axis] = 0.5 * L, other
        p = lay.project(w)
        out = p - centre
        out = out / (np.linalg.norm(out) + 1e-9)
        q = p + out * 30 * lay.ui
        d.text((q[0], q[1]), "xy"[axis], fill=TEXT + (255,), font=small, anchor="mm")
    # z ticks
    for v in ticks:
        z = zh * float(scene.norm(v))
        p = lay.project([left[0], left[1], z])
        d.line([(p[0] - 4 * lay.ui, p[1]), (p[0], p[1])], fill=MUTED + (255,), width=1)
        d.text((p[0] - 6 * lay.ui, p[1]), fmt(v), fill=MUTED + (255,), font=small, anchor="rm")
    top = lay.project([left[0], left[1], zh])
    d.text((top[0], top[1] - 8 * lay.ui), "\u03c1(x, y, t)", fill=TEXT + (255,), font=big, anchor="mb")


__all__ = ["font", "fmt", "annotate", "label_layer", "field_annotate", "field_label_layer"]
