"""NumPy twins of the sensors, cells and robots (docs/model.md §5-9), sharing
no code with the kernels."""

from __future__ import annotations

import math

import numpy as np

SNAP = 1e-9  # of a spacing: a point this close to a node reads it exactly (§5)


def bilinear_stencil(sc, q: np.ndarray) -> tuple:
    """(i0, j0, tx, ty): the base node and fractions of each point q (n, 2)
    between the four nodes around it (§5), a point within SNAP of a spacing
    of a node snapped onto it; the twin of mobile.bilinear_stencil."""
    fx = q[:, 0] / sc.hx
    fy = q[:, 1] / sc.hy
    i0 = np.clip(np.floor(fx + SNAP).astype(np.int64), 0, sc.grid.nx - 2)
    j0 = np.clip(np.floor(fy + SNAP).astype(np.int64), 0, sc.grid.ny - 2)
    tx = np.clip(fx - i0, 0.0, 1.0)
    ty = np.clip(fy - j0, 0.0, 1.0)
    tx[np.abs(tx) < SNAP] = 0.0
    ty[np.abs(ty) < SNAP] = 0.0
    tx[np.abs(tx - 1) < SNAP] = 1.0
    ty[np.abs(ty - 1) < SNAP] = 1.0
    return i0.astype(np.int32), j0.astype(np.int32), tx, ty


def read_bilinear(rho: np.ndarray, stencil: tuple) -> np.ndarray:
    """rho at the points of a :func:`bilinear_stencil`."""
    i0, j0, tx, ty = stencil
    return ((1 - tx) * (1 - ty) * rho[i0, j0] + tx * (1 - ty) * rho[i0 + 1, j0]
            + (1 - tx) * ty * rho[i0, j0 + 1] + tx * ty * rho[i0 + 1, j0 + 1])


def nearest_labels(q, p):
    """Brute-force nearest robot, ties to the lower index (§6)."""
    d = ((q[:, None, :] - p[None, :, :]) ** 2).sum(-1)
    return np.argmin(d, axis=1)  # argmin returns the first minimum: the lower index


def centroids(q, p, readings, labels):
    """Density max(reading, 0); a cell of mass <= 1e-12 keeps its robot's position (§6)."""
    n = len(p)
    phi = np.maximum(readings, 0.0)
    c = p.copy()
    for i in range(n):
        m = phi[labels == i].sum()
        if m > 1e-12:
            c[i] = (phi[labels == i, None] * q[labels == i]).sum(0) / m
    return c


def repulsive_force(p, v, po, vo, radius, rho_0, eta, a_max):
    """Ge & Cui's velocity-aware repulsive force and whether a collision is
    unavoidable (§9, paper eqs. 6-9): (force, 0 or 1)."""
    rel = po - p
    d_c = math.hypot(rel[0], rel[1])
    if d_c <= 1e-12:
        return np.zeros(2), 0
    n = rel / d_c
    v_rel = v - vo
    v_ro = v_rel @ n
    if v_ro <= 0:
        return np.zeros(2), 0
    gap = d_c - radius - v_ro * v_ro / (2 * a_max)
    if gap <= 0:
        return -a_max * n, 1
    if gap >= rho_0:
        return np.zeros(2), 0
    perp = v_rel - v_ro * n
    vp = math.hypot(perp[0], perp[1])
    n_perp = perp / vp if vp > 0 else np.zeros(2)
    g2 = gap * gap
    return -eta / g2 * (1 + v_ro / a_max) * n + eta * v_ro * vp / (d_c * a_max * g2) * n_perp, 0


def repulsive_potential(p, v, po, vo, radius, rho_0, eta, a_max):
    """U of paper eq. 8 with rho_m = v_RO^2 / (2 a_max) (§9): the force above
    is minus its gradient in p and v."""
    rel = po - p
    d_c = np.linalg.norm(rel)
    n = rel / d_c
    v_ro = (v - vo) @ n
    if v_ro <= 0:
        return 0.0
    gap = d_c - radius - v_ro ** 2 / (2 * a_max)
    if gap >= rho_0:
        return 0.0
    return eta * (1 / gap - 1 / rho_0)
