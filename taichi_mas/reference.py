"""A plain NumPy implementation of a whole scenario, step for step (docs/model.md §11).

What a user would write without Taichi: array slicing for the stencil and a
Python loop over steps and robots. It serves twice: as the baseline of
`taichi-mas bench` (the paper scenario) and as an independent end-to-end
check of the kernels in the tests. Exact cells only; no noise.
"""

from __future__ import annotations

import math

import numpy as np

from .layouts import path_position, sensor_positions


def _weights(nx, ny):
    wx = np.ones(nx)
    wx[[0, -1]] = 0.5
    wy = np.ones(ny)
    wy[[0, -1]] = 0.5
    return np.outer(wx, wy)


def _splat(rho, fixed, area, hx, hy, x, y, amount):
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


def repulsive_force(p, v, po, vo, radius, rho_0, eta, a_max):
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


def run(sc) -> dict:
    """Returns {'t', 'mass', 'sensor_sum', 'safe_fraction', 'pos' (rows, n, 2), 'release', 'field'}."""
    nx, ny, hx, hy = sc.grid.nx, sc.grid.ny, sc.hx, sc.hy
    k, dt, s = sc.diffusion.k, sc.time.dt, sc.substeps
    dt_s = dt / s
    from .simulation import initial_field, sensor_stencil

    rho = initial_field(sc)
    w = _weights(nx, ny)
    area = w * hx * hy
    b = sc.boundary
    fixed = np.zeros((nx, ny), dtype=bool)
    val = np.zeros((nx, ny))
    for side, sl in (("x0", np.s_[0, :]), ("x1", np.s_[-1, :]), ("y0", np.s_[:, 0]), ("y1", np.s_[:, -1])):
        if getattr(b, side).type == "dirichlet":
            fixed[sl], val[sl] = True, getattr(b, side).C
    q = sensor_positions(sc)
    ij, tt = sensor_stencil(sc, q)
    i0, j0, tx, ty = ij[:, 0], ij[:, 1], tt[:, 0], tt[:, 1]
    p = np.array(sc.robot_positions, dtype=np.float64).reshape(-1, 2)
    n_r = len(p)
    v = np.zeros_like(p)
    c = p.copy()
    labels = np.zeros(len(q), dtype=np.int64)
    count = np.zeros(n_r)
    mode = sc.control.mode
    out = {key: [] for key in ("t", "mass", "sensor_sum", "safe_fraction", "pos", "release")}
    g = np.empty((nx + 2, ny + 2))
    for n in range(sc.n_steps + 1):
        t = n * dt
        r = ((1 - tx) * (1 - ty) * rho[i0, j0] + tx * (1 - ty) * rho[np.minimum(i0 + 1, nx - 1), j0]
             + (1 - tx) * ty * rho[i0, np.minimum(j0 + 1, ny - 1)]
             + tx * ty * rho[np.minimum(i0 + 1, nx - 1), np.minimum(j0 + 1, ny - 1)])
        active = n >= sc.react_step
        if n_r and active and n % sc.period_steps == 0:
            d = ((q[:, None, :] - p[None, :, :]) ** 2).sum(-1)
            labels = np.argmin(d, axis=1)
            phi = np.maximum(r, 0.0)
            m = np.bincount(labels, phi, n_r)
            mx = np.bincount(labels, phi * q[:, 0], n_r)
            my = np.bincount(labels, phi * q[:, 1], n_r)
            count = np.bincount(labels, None, n_r)
            ok = m > 1e-12
            c = p.copy()
            c[ok, 0], c[ok, 1] = mx[ok] / m[ok], my[ok] / m[ok]
        u = np.zeros(n_r)
        if n_r and active and mode != "uncontrolled":
            sums = np.bincount(labels, r, n_r)
            has = count > 0
            u[has] = np.maximum(0.0, sc.control.K_c * sums[has] / count[has])
        out["t"].append(t)
        out["mass"].append(float((w * rho).sum() * hx * hy))
        out["sensor_sum"].append(float(r.sum()))
        out["safe_fraction"].append(float(np.mean((r >= sc.sensors.safe_min) & (r <= sc.sensors.safe_max))))
        out["pos"].append(p.copy())
        out["release"].append(u.copy())
        if n == sc.n_steps:
            break
        for sub in range(s):
            ts = t + sub * dt_s
            g[1:-1, 1:-1] = rho
            g[0, 1:-1] = rho[1] + 2 * hx * (b.x0.C1 + b.x0.C2 * rho[0])
            g[-1, 1:-1] = rho[-2] + 2 * hx * (b.x1.C1 + b.x1.C2 * rho[-1])
            g[1:-1, 0] = rho[:, 1] + 2 * hy * (b.y0.C1 + b.y0.C2 * rho[:, 0])
            g[1:-1, -1] = rho[:, -2] + 2 * hy * (b.y1.C1 + b.y1.C2 * rho[:, -1])
            rho = rho + (k * dt_s / hx ** 2) * (g[2:, 1:-1] + g[:-2, 1:-1] - 2 * rho) \
                + (k * dt_s / hy ** 2) * (g[1:-1, 2:] + g[1:-1, :-2] - 2 * rho)
            rho[fixed] = val[fixed]
            for src in sc.sources:
                a = src.strength * (math.exp(-src.decay * ts) if src.profile == "exp" else 1.0)
                if src.t_on <= ts < src.t_off and a != 0.0:
                    x, y = path_position([src.position, *src.waypoints], src.speed, ts)[0]
                    _splat(rho, fixed, area, hx, hy, x, y, a * dt_s)
            for i in range(n_r):
                if u[i] != 0.0:
                    _splat(rho, fixed, area, hx, hy, p[i, 0], p[i, 1], -u[i] * dt_s)
        if n_r and active and mode == "cvt":
            a_max = sc.robots.a_max
            for i in range(n_r):
                f = -sc.robots.k_p * (p[i] - c[i]) - sc.robots.k_v * v[i]
                for ob in sc.obstacles:
                    po, vo = path_position(ob.waypoints, ob.speed, t)
                    f = f + repulsive_force(p[i], v[i], po, vo, ob.radius, sc.avoidance.rho_0,
                                            sc.avoidance.eta, a_max)[0]
                nf = math.hypot(f[0], f[1])
                if nf > a_max:
                    f = f * (a_max / nf)
                v[i] = v[i] + f * dt
                p[i] = p[i] + v[i] * dt
                for ax, L in ((0, sc.grid.Lx), (1, sc.grid.Ly)):
                    if p[i, ax] < 0:
                        p[i, ax], v[i, ax] = 0.0, max(v[i, ax], 0.0)
                    if p[i, ax] > L:
                        p[i, ax], v[i, ax] = L, min(v[i, ax], 0.0)
    res = {key: np.array(val_) for key, val_ in out.items()}
    res["field"] = rho
    return res
