"""Colours of the renders: a diverging map built in CIELAB, the value norm, overlay colours.

The field is signed (docs/model.md §1: positive = pollutant, negative = excess
neutraliser), so the map is diverging and centred on 0: blue for overdose,
neutral near-white at 0, red for pollutant. Each half is a straight line in
CIELAB between the end and the neutral colour, so every step of the table
changes the colour by the same CIELAB distance (within a half), and the two
ends have nearly the same lightness, so neither sign looks heavier.

The norm maps a concentration to [-1, 1]. It is linear up to ``linthresh``
and logarithmic above, because the paper's field spans two decades (a source
peak of about 0.3 against the safe level 0.02 and a tail of 0.01 by t = 4 s)
and one fixed range per run has to show all of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Moreland's cool-warm ends (Moreland 2009, "Diverging Color Maps for
# Scientific Visualization"): a blue and a red of equal CIELAB lightness.
BLUE = (59, 76, 192)
RED = (180, 4, 38)
NEUTRAL = (247, 247, 247)
N_LUT = 257  # odd, so that 0 falls exactly on the neutral entry

# sRGB (IEC 61966-2-1) primaries to XYZ, D65 white
_M = np.array([[0.4124564, 0.3575761, 0.1804375],
               [0.2126729, 0.7151522, 0.0721750],
               [0.0193339, 0.1191920, 0.9503041]])
_WHITE = _M @ np.ones(3)


def srgb_to_lab(rgb) -> np.ndarray:
    """sRGB in 0..255, (..., 3) -> CIELAB (L*, a*, b*), D65."""
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    xyz = lin @ _M.T / _WHITE
    d = 6 / 29
    f = np.where(xyz > d ** 3, np.cbrt(xyz), xyz / (3 * d * d) + 4 / 29)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1)


def lab_to_srgb(lab) -> np.ndarray:
    """CIELAB -> sRGB in 0..255 (float, clipped to the gamut)."""
    lab = np.asarray(lab, dtype=np.float64)
    fy = (lab[..., 0] + 16) / 116
    f = np.stack([fy + lab[..., 1] / 500, fy, fy - lab[..., 2] / 200], -1)
    d = 6 / 29
    xyz = np.where(f > d, f ** 3, 3 * d * d * (f - 4 / 29)) * _WHITE
    lin = np.clip(xyz @ np.linalg.inv(_M).T, 0.0, 1.0)
    c = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    return 255.0 * c


def diverging(n: int = N_LUT, low=BLUE, neutral=NEUTRAL, high=RED) -> np.ndarray:
    """(n, 3) float RGB 0..255: entry 0 = low, entry (n-1)/2 = neutral, entry n-1 = high.

    n must be odd so that 0 falls exactly on an entry; each half is linear in CIELAB.
    """
    if n < 3 or n % 2 == 0:
        raise ValueError(f"diverging colour table size {n} must be odd and >= 3 (0 must fall on an entry)")
    s = np.linspace(-1.0, 1.0, n)[:, None]
    lo, mid, hi = srgb_to_lab(low), srgb_to_lab(neutral), srgb_to_lab(high)
    lab = np.where(s < 0, mid + (-s) * (lo - mid), mid + s * (hi - mid))
    return lab_to_srgb(lab)


def sequential(n: int = N_LUT, low=NEUTRAL, high=RED) -> np.ndarray:
    """(n, 3) float RGB 0..255 from low to high, linear in CIELAB: the
    diverging table's upper half at full resolution, for a field that never
    goes negative (the field view)."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    lo, hi = srgb_to_lab(low), srgb_to_lab(high)
    return lab_to_srgb(lo + s * (hi - lo))


def lookup(table: np.ndarray, s) -> np.ndarray:
    """The NumPy twin of the kernels' table lookup: s in [-1, 1] -> nearest entry."""
    n = len(table)
    k = np.clip(np.floor((np.clip(s, -1, 1) + 1) * 0.5 * (n - 1) + 0.5), 0, n - 1).astype(np.int64)
    return table[k]


@dataclass(frozen=True)
class Norm:
    """Concentration -> [-1, 1]: s = sign(v) log(1 + |v|/c) / log(1 + vmax/c), clipped.

    Linear for |v| << c (= linthresh), logarithmic above; s(0) = 0, s(+-vmax) = +-1.
    linthresh <= 0 gives the plain linear map v / vmax.
    """

    vmax: float
    linthresh: float

    def __post_init__(self):
        if not (self.vmax > 0 and math.isfinite(self.vmax)):
            raise ValueError(f"colour range vmax = {self.vmax!r} must be a positive finite number "
                             "(render.vmax in the config)")

    @property
    def log_scale(self) -> float:
        """1 / log(1 + vmax/c), or 0 for the linear map (what the kernels receive)."""
        return 1.0 / math.log1p(self.vmax / self.linthresh) if self.linthresh > 0 else 0.0

    def __call__(self, v):
        v = np.asarray(v, dtype=np.float64)
        if self.linthresh <= 0:
            s = v / self.vmax
        else:
            s = np.sign(v) * np.log1p(np.abs(v) / self.linthresh) * self.log_scale
        return np.clip(s, -1.0, 1.0)

    def inverse(self, s):
        s = np.asarray(s, dtype=np.float64)
        if self.linthresh <= 0:
            return s * self.vmax
        return np.sign(s) * self.linthresh * np.expm1(np.abs(s) / self.log_scale)


def nice_ceil(x: float) -> float:
    """The smallest of 1, 1.5, 2, 2.5, 3, 4, 5, 6, 8 x 10^k that is >= x (readable colour-bar ends)."""
    if not (x > 0 and math.isfinite(x)):
        raise ValueError(f"nice_ceil needs a positive finite number, got {x!r}")
    e = math.floor(math.log10(x))
    for m in (1, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10):
        v = m * 10.0 ** e
        if v >= x * (1 - 1e-12):
            return v
    return 10.0 ** (e + 1)


def choose_norm(sc, max_abs: float) -> Norm:
    """The run's fixed colour (and height) range.

    vmax = render.vmax when it is > 0; otherwise max |rho| over the frames,
    rounded up by :func:`nice_ceil` (a run with a zero field gets the safe
    band's upper bound, or 1). linthresh = sensors.safe_max, the paper's safe
    level, so "safe" is the linear part of the map; vmax/10 when that is <= 0.
    """
    vmax = sc.render.vmax
    if vmax <= 0:
        if max_abs > 0 and math.isfinite(max_abs):
            vmax = nice_ceil(max_abs)
        else:
            vmax = sc.sensors.safe_max if sc.sensors.safe_max > 0 else 1.0
    lin = sc.sensors.safe_max if sc.sensors.safe_max > 0 else vmax / 10
    return Norm(vmax=float(vmax), linthresh=float(lin))


SIGNED_FRACTION = 1e-3  # without a safe band below 0, the field view turns diverging below -this x vmax


def percentile_norm(sc, views) -> Norm:
    """The field view's fixed colour range, from the aggregated pixels of every frame.

    vmax = render.vmax when it is > 0; otherwise the render.percentile-th
    percentile of |rho| over the pixels above the safe level (sensors.safe_max)
    of all frames, rounded up by nice_ceil: a few needle peaks at point
    sources cover few pixels, so they saturate instead of setting the range.
    With no pixel above the safe level, the largest |rho|, as choose_norm.
    The same log-linear norm as the paper's view (linthresh = safe_max).
    """
    a = np.abs(np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in views])) if len(views) else np.zeros(1)
    a = a[np.isfinite(a)]
    top = float(a.max()) if a.size else 0.0
    lin = sc.sensors.safe_max if sc.sensors.safe_max > 0 else 0.0
    above = a[a > lin] if lin > 0 else a[a > 0]
    v = float(np.percentile(above, sc.render.percentile)) if above.size else top
    return choose_norm(sc, v)


# Overlay colours (0..255). Robots get colours that stay visible over blue,
# white and red alike (no blue, no red), in the order robot 1, 2, ...
ROBOT_COLOURS = np.array([
    (46, 160, 44),    # green
    (255, 200, 0),    # gold
    (148, 80, 200),   # purple
    (0, 190, 190),    # teal
    (255, 127, 14),   # orange
    (140, 86, 60),    # brown
    (230, 110, 200),  # pink
    (170, 170, 30),   # olive
], dtype=np.float64)
INK = {
    "black": (20, 20, 20),
    "sensor": (70, 70, 70),
    "voronoi": (25, 25, 25),
    "obstacle": (15, 15, 15),
    "influence": (40, 40, 40),
    "path": (110, 110, 110),
    "source": (0, 0, 0),
    "white": (255, 255, 255),
    "frame": (90, 90, 90),
    # boundary segments along the top view's edge: hues the field's blue-white-red table has not
    "dirichlet": (0, 130, 70),
    "robin": (200, 0, 170),
}
# the field view's own inks (apart from INK, whose colours every paper GIF's palette reserves)
FIELD_INK = {
    "inside": (255, 190, 0),  # a ring around a robot inside an obstacle
    "moving_sensor": (0, 150, 170),  # sensors that move or are steered; static ones are INK["sensor"]
    "robot_edge": (30, 30, 30),
    "cell": (130, 130, 130),  # cell edges: lighter than the map's frame, so they do not read as a border
}
# the field view's robots, coloured by release rate: grey for none, then pale to dark green
# up to the run's largest (hues the field's tables have not)
RELEASE_NONE = (150, 150, 150)
RELEASE_LOW = (170, 225, 160)
RELEASE_HIGH = (0, 120, 45)
N_RELEASE = 9  # colours of the release ramp (the palette the GIF keeps for them)


def release_ramp(n: int = N_RELEASE) -> np.ndarray:
    """(n, 3) RGB 0..255: RELEASE_NONE, then n - 1 steps from RELEASE_LOW to RELEASE_HIGH, linear in CIELAB."""
    return np.vstack([np.asarray(RELEASE_NONE, dtype=np.float64), sequential(n - 1, RELEASE_LOW, RELEASE_HIGH)])


def robot_colour(i: int) -> np.ndarray:
    return ROBOT_COLOURS[i % len(ROBOT_COLOURS)]


__all__ = ["BLUE", "RED", "NEUTRAL", "N_LUT", "srgb_to_lab", "lab_to_srgb", "diverging", "sequential", "lookup",
           "Norm", "nice_ceil", "choose_norm", "percentile_norm", "release_ramp", "ROBOT_COLOURS", "INK", "FIELD_INK", "robot_colour"]
