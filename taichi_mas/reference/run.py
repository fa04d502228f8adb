"""A plain NumPy implementation of a whole scenario, step for step (docs/model.md §11).

What a user would write without Taichi: array slicing for the stencil and a
Python loop over steps and robots, built from the twins of
:mod:`.field` and :mod:`.network`; it shares with the engine only the
set-up geometry of :mod:`taichi_mas.layouts`. It serves twice: as the
baseline of `taichi-mas bench` (the paper scenario) and as an independent
end-to-end check of the kernels in the tests. Exact cells only; no noise;
moving sensors on paths (docs/model.md §5.1), not steered ones.
"""

from __future__ import annotations

import math

import numpy as np

from ..layouts import path_group_positions, path_position, sensor_positions
from .field import geometry, initial_field, step_field, trapezoid_mass
from .network import bilinear_stencil, read_bilinear, repulsive_force


def run(sc) -> dict:
    """Returns {'t', 'mass', 'sensor_sum', 'safe_fraction', 'pos' (rows, n, 2), 'release', 'field'}."""
    hx, hy = sc.hx, sc.hy
    dt, s = sc.time.dt, sc.substeps
    dt_s = dt / s
    rho = initial_field(sc)
    q = sensor_positions(sc)
    stencil = bilinear_stencil(sc, q)
    geom = geometry(sc)
    p = np.array(sc.robot_positions, dtype=np.float64).reshape(-1, 2)
    n_r = len(p)
    v = np.zeros_like(p)
    c = p.copy()
    labels = np.zeros(len(q), dtype=np.int64)
    count = np.zeros(n_r)
    mode = sc.control.mode
    out = {key: [] for key in ("t", "mass", "sensor_sum", "safe_fraction", "pos", "release")}
    moving = bool(sc.sensors.groups)
    for n in range(sc.n_steps + 1):
        t = n * dt
        if moving:  # where the groups' paths have taken the sensors by t
            q = path_group_positions(sc, t)
            stencil = bilinear_stencil(sc, q)
        r = read_bilinear(rho, stencil)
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
        out["mass"].append(trapezoid_mass(rho, hx, hy))
        out["sensor_sum"].append(float(r.sum()))
        out["safe_fraction"].append(float(np.mean((r >= sc.sensors.safe_min) & (r <= sc.sensors.safe_max))))
        out["pos"].append(p.copy())
        out["release"].append(u.copy())
        if n == sc.n_steps:
            break

        def sources_at(ts, u=u, p=p):
            # the disturbances, then the actuators' release at the robots (§4, §7)
            pts = []
            for src in sc.sources:
                a = src.strength * (math.exp(-src.decay * ts) if src.profile == "exp" else 1.0)
                if src.t_on <= ts < src.t_off:
                    x, y = path_position([src.position, *src.waypoints], src.speed, ts)[0]
                    pts.append((x, y, a))
            return pts + [(p[i, 0], p[i, 1], -u[i]) for i in range(n_r)]

        for sub in range(s):
            rho = step_field(rho, sc, sources_at, t + sub * dt_s, geom)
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
