"""Slow, obvious NumPy twins of the kernels (STYLE.md rule 9); tests only."""

import numpy as np

from taichi_mas.reference import _weights as reference_weights


def step_field(rho, sc, sources_at=None, t=0.0):
    """One explicit substep of docs/model.md §2-4, written straight from docs/model.md with
    ghost nodes in a padded array. sources_at(t) -> [(x, y, mass_rate)]."""
    nx, ny = rho.shape
    hx, hy, k = sc.hx, sc.hy, sc.diffusion.k
    dt_s = sc.time.dt / sc.substeps
    b = sc.boundary
    g = np.zeros((nx + 2, ny + 2))
    g[1:-1, 1:-1] = rho
    # ghost nodes: rho_g = rho_inner + 2h (C1 + C2 rho_b)
    g[0, 1:-1] = rho[1, :] + 2 * hx * (b.x0.C1 + b.x0.C2 * rho[0, :])
    g[-1, 1:-1] = rho[-2, :] + 2 * hx * (b.x1.C1 + b.x1.C2 * rho[-1, :])
    g[1:-1, 0] = rho[:, 1] + 2 * hy * (b.y0.C1 + b.y0.C2 * rho[:, 0])
    g[1:-1, -1] = rho[:, -2] + 2 * hy * (b.y1.C1 + b.y1.C2 * rho[:, -1])
    lap = ((g[2:, 1:-1] - 2 * rho + g[:-2, 1:-1]) / hx ** 2
           + (g[1:-1, 2:] - 2 * rho + g[1:-1, :-2]) / hy ** 2)
    new = rho + dt_s * k * lap
    fixed = np.zeros_like(rho, dtype=bool)
    val = np.zeros_like(rho)
    # Dirichlet: x sides first, then y sides overwrite (the y side wins)
    for side, sl in (("x0", np.s_[0, :]), ("x1", np.s_[-1, :]), ("y0", np.s_[:, 0]), ("y1", np.s_[:, -1])):
        s = getattr(b, side)
        if s.type == "dirichlet":
            fixed[sl] = True
            val[sl] = s.C
    w = trapezoid_weights(nx, ny)
    for (x, y, a) in (sources_at(t) if sources_at else []):
        fx, fy = x / hx, y / hy
        i0 = min(max(int(np.floor(fx)), 0), nx - 2)
        j0 = min(max(int(np.floor(fy)), 0), ny - 2)
        tx, ty = fx - i0, fy - j0
        for di, dj, wt in ((0, 0, (1 - tx) * (1 - ty)), (1, 0, tx * (1 - ty)), (0, 1, (1 - tx) * ty), (1, 1, tx * ty)):
            ii, jj = i0 + di, j0 + dj
            if not fixed[ii, jj]:
                new[ii, jj] += a * dt_s * wt / (w[ii, jj] * hx * hy)
    new[fixed] = val[fixed]
    return new


def trapezoid_weights(nx, ny):
    return reference_weights(nx, ny)


def trapezoid_mass(rho, hx, hy):
    return float((trapezoid_weights(*rho.shape) * rho).sum() * hx * hy)


def nearest_labels(q, p):
    """Brute-force nearest robot, ties to the lower index."""
    d = ((q[:, None, :] - p[None, :, :]) ** 2).sum(-1)
    return np.argmin(d, axis=1)  # argmin returns the first minimum: the lower index


def centroids(q, p, readings, labels):
    n = len(p)
    phi = np.maximum(readings, 0.0)
    c = p.copy()
    for i in range(n):
        m = phi[labels == i].sum()
        if m > 1e-12:
            c[i] = (phi[labels == i, None] * q[labels == i]).sum(0) / m
    return c


def repulsive_potential(p, v, po, vo, radius, rho_0, eta, a_max):
    """U of paper eq. 8 with rho_m of docs/model.md §9 = v_RO^2 / (2 a_max)."""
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
