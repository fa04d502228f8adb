"""NumPy twins of the field (docs/model.md §1-4): written from the model with
array slicing and ghost nodes in a padded array, sharing no code with the
kernels."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def trapezoid_weights(nx: int, ny: int) -> np.ndarray:
    """w_ij of the trapezoid rule: 1 inside, 1/2 on an edge, 1/4 at a corner (§1)."""
    wx = np.ones(nx)
    wx[[0, -1]] = 0.5
    wy = np.ones(ny)
    wy[[0, -1]] = 0.5
    return np.outer(wx, wy)


def trapezoid_mass(rho: np.ndarray, hx: float, hy: float) -> float:
    return float((trapezoid_weights(*rho.shape) * rho).sum() * hx * hy)


def side_conditions(sc, side: str) -> dict[str, np.ndarray]:
    """type ("dirichlet" or "robin"), C, C1, C2 of every node along a side
    (§3): the side's own, then each segment over the nodes whose coordinate
    along the side (y on x0/x1, x on y0/y1) lies in its closed range, to
    1e-9 of a spacing."""
    s = getattr(sc.boundary, side)
    n, h = (sc.grid.ny, sc.hy) if side in ("x0", "x1") else (sc.grid.nx, sc.hx)
    at = np.arange(n) * h
    out = {"dirichlet": np.full(n, s.type == "dirichlet"), "C": np.full(n, s.C), "C1": np.full(n, s.C1),
           "C2": np.full(n, s.C2)}
    for seg in s.segments:
        held = (at >= seg.range[0] - 1e-9 * h) & (at <= seg.range[1] + 1e-9 * h)
        out["dirichlet"][held] = seg.type == "dirichlet"
        for key in ("C", "C1", "C2"):
            out[key][held] = getattr(seg, key)
    return out


def dirichlet_nodes(sc) -> tuple[np.ndarray, np.ndarray]:
    """(fixed, value) of every node: x sides first, then the y sides, which
    win at a corner where both are Dirichlet (§3)."""
    nx, ny = sc.grid.nx, sc.grid.ny
    fixed = np.zeros((nx, ny), dtype=bool)
    val = np.zeros((nx, ny))
    for side, sl in (("x0", np.s_[0, :]), ("x1", np.s_[-1, :]), ("y0", np.s_[:, 0]), ("y1", np.s_[:, -1])):
        c = side_conditions(sc, side)
        d = c["dirichlet"]
        fixed[sl] = fixed[sl] | d
        val[sl] = np.where(d, c["C"], val[sl])
    return fixed, val


def initial_field(sc) -> np.ndarray:
    """rho at t = 0 (§1), the Dirichlet values holding from the start."""
    nx, ny, ini = sc.grid.nx, sc.grid.ny, sc.initial
    if ini.type == "zero":
        f = np.zeros((nx, ny))
    elif ini.type == "gaussian":
        x = np.arange(nx)[:, None] * sc.hx
        y = np.arange(ny)[None, :] * sc.hy
        f = ini.amplitude * np.exp(-((x - ini.center[0]) ** 2 + (y - ini.center[1]) ** 2) / (2 * ini.sigma ** 2))
    else:
        path = Path(ini.path)
        if not path.is_absolute() and sc.source_file and not sc.source_file.startswith("<"):
            path = Path(sc.source_file).parent / path
        f = np.load(path).astype(np.float64)
    fixed, val = dirichlet_nodes(sc)
    f[fixed] = val[fixed]
    return f


def splat(rho, fixed, area, hx, hy, x, y, amount) -> None:
    """Add `amount` of mass at (x, y), bilinearly, each share divided by its
    node's trapezoid area (area = trapezoid_weights * hx * hy); a Dirichlet
    node takes none (§4)."""
    nx, ny = rho.shape
    fx, fy = x / hx, y / hy
    i0 = min(max(int(math.floor(fx)), 0), nx - 2)
    j0 = min(max(int(math.floor(fy)), 0), ny - 2)
    tx = min(max(fx - i0, 0.0), 1.0)
    ty = min(max(fy - j0, 0.0), 1.0)
    for di, dj, w in ((0, 0, (1 - tx) * (1 - ty)), (0, 1, (1 - tx) * ty), (1, 0, tx * (1 - ty)), (1, 1, tx * ty)):
        ii, jj = i0 + di, j0 + dj
        if w != 0.0 and not fixed[ii, jj]:
            rho[ii, jj] += amount * w / area[ii, jj]


def geometry(sc) -> tuple:
    """(Dirichlet nodes, their values, trapezoid areas): what every substep of
    a run reuses."""
    fixed, val = dirichlet_nodes(sc)
    return fixed, val, trapezoid_weights(sc.grid.nx, sc.grid.ny) * sc.hx * sc.hy


def step_field(rho, sc, sources_at=None, t=0.0, geom=None) -> np.ndarray:
    """One explicit substep (§2-4): rho + dt_s k L(rho) with Robin ghost nodes
    rho_g = rho_inner + 2h (C1 + C2 rho_b), the Dirichlet nodes set, then the
    point sources sources_at(t) -> [(x, y, mass rate)] splatted. geom: the
    run's :func:`geometry`, else computed here."""
    nx, ny = rho.shape
    hx, hy, k = sc.hx, sc.hy, sc.diffusion.k
    dt_s = sc.time.dt / sc.substeps
    c = {side: side_conditions(sc, side) for side in ("x0", "x1", "y0", "y1")}
    g = np.zeros((nx + 2, ny + 2))
    g[1:-1, 1:-1] = rho
    g[0, 1:-1] = rho[1, :] + 2 * hx * (c["x0"]["C1"] + c["x0"]["C2"] * rho[0, :])
    g[-1, 1:-1] = rho[-2, :] + 2 * hx * (c["x1"]["C1"] + c["x1"]["C2"] * rho[-1, :])
    g[1:-1, 0] = rho[:, 1] + 2 * hy * (c["y0"]["C1"] + c["y0"]["C2"] * rho[:, 0])
    g[1:-1, -1] = rho[:, -2] + 2 * hy * (c["y1"]["C1"] + c["y1"]["C2"] * rho[:, -1])
    lap = ((g[2:, 1:-1] - 2 * rho + g[:-2, 1:-1]) / hx ** 2
           + (g[1:-1, 2:] - 2 * rho + g[1:-1, :-2]) / hy ** 2)
    new = rho + dt_s * k * lap
    fixed, val, area = geom or geometry(sc)
    new[fixed] = val[fixed]
    for (x, y, a) in (sources_at(t) if sources_at else []):
        if a != 0.0:
            splat(new, fixed, area, hx, hy, x, y, a * dt_s)
    return new
