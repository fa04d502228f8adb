"""Where sensors and robots start: set-up geometry, computed once in NumPy."""

from __future__ import annotations

import math

import numpy as np


def _mesh(x_range, y_range, nx: int, ny: int) -> np.ndarray:
    xs = np.linspace(x_range[0], x_range[1], nx)
    ys = np.linspace(y_range[0], y_range[1], ny)
    X, Y = np.meshgrid(xs, ys, indexing="xy")
    return np.stack([X.ravel(), Y.ravel()], axis=1)


def layout_positions(sc) -> np.ndarray:
    """The static layout's sensors (sensors.layout), row-major in y then x."""
    se = sc.sensors
    if se.layout == "none":
        return np.zeros((0, 2))
    if se.layout == "list":
        return np.asarray(se.points, dtype=np.float64).reshape(-1, 2)
    if se.layout == "mesh":
        return _mesh(se.x_range, se.y_range, se.nx, se.ny)
    # every stride-th node, boundary included
    X, Y = np.meshgrid(np.arange(0, sc.grid.nx, se.stride) * sc.hx, np.arange(0, sc.grid.ny, se.stride) * sc.hy,
                       indexing="xy")
    return np.stack([X.ravel(), Y.ravel()], axis=1)


def group_points(g) -> np.ndarray:
    """(n, 2) the sensors of a moving group (config.SensorGroup) at t = 0."""
    if g.points:
        return np.asarray(g.points, dtype=np.float64).reshape(-1, 2)
    return _mesh(g.x_range, g.y_range, g.nx, g.ny)


def sensor_positions(sc) -> np.ndarray:
    """(n_sensors, 2) sensor coordinates at t = 0, docs/model.md §5: the
    layout's, then each moving group's in order."""
    return np.concatenate([layout_positions(sc), *(group_points(g) for g in sc.sensors.groups)]).reshape(-1, 2)


def sensors_move(sc) -> bool:
    """Some sensor moves: a group on a path with somewhere to go, or steered
    (docs/model.md §5.1). A group that stays put is the static layout."""
    return any(g.steer != "path" or (g.waypoints and g.speed > 0) for g in sc.sensors.groups)


def path_group_positions(sc, t: float) -> np.ndarray:
    """The sensors at time t where every group follows a path (the kernels'
    mobile.move, for figures and checks; not used when stepping)."""
    out = [layout_positions(sc)]
    for g in sc.sensors.groups:
        if g.steer != "path":
            raise ValueError("a steered group's positions are the run's state, not a function of time")
        pts = group_points(g)
        p, _ = path_position([pts[0], *g.waypoints], g.speed, t)
        out.append(pts + (p - pts[0]))
    return np.concatenate(out).reshape(-1, 2)


def sensor_count(sc) -> int:
    """len(sensor_positions(sc)), counted without building them."""
    se = sc.sensors
    groups = sum(len(g.points) or g.nx * g.ny for g in se.groups)
    if se.layout == "none":
        return groups
    if se.layout == "list":
        return len(se.points) + groups
    if se.layout == "mesh":
        return se.nx * se.ny + groups
    return -(-sc.grid.nx // se.stride) * -(-sc.grid.ny // se.stride) + groups


def robot_positions(sc) -> tuple[tuple[float, float], ...]:
    r = sc.robots
    if r.layout == "list":
        return tuple(tuple(map(float, p)) for p in r.positions)
    n, Lx, Ly = r.count, sc.grid.Lx, sc.grid.Ly
    if r.layout == "grid":
        # a near-square lattice of cell centres; the paper's 4 sit at thirds
        cols = min(n, max(1, math.ceil(math.sqrt(n * Lx / Ly))))  # bounded: a domain of any aspect
        rows = math.ceil(n / cols)
        pts = [((c + 0.5) * Lx / cols, (q + 0.5) * Ly / rows) for q in range(rows) for c in range(cols)]
        return tuple(pts[:n])
    rng = np.random.default_rng(r.seed)
    xy = rng.uniform([0, 0], [Lx, Ly], size=(n, 2))
    return tuple(map(tuple, xy.tolist()))


def path_position(points, speed: float, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity along a waypoint path at time t (the kernels'
    ``motion.path_state``, for plotting and set-up; not used when stepping)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    remaining = speed * t
    for a, e in zip(pts[:-1], pts[1:]):
        seg = float(np.linalg.norm(e - a))
        if remaining < seg:
            d = (e - a) / seg
            return a + remaining * d, speed * d
        remaining -= seg
    return pts[-1].copy(), np.zeros(2)


def obstacle_positions(sc, t: float) -> np.ndarray:
    """(n_obstacles, 2) obstacle centres at time t."""
    return np.array([path_position(o.waypoints, o.speed, t)[0] for o in sc.obstacles]).reshape(-1, 2)


def source_positions(sc, t: float) -> np.ndarray:
    return np.array([path_position([s.position, *s.waypoints], s.speed, t)[0]
                     for s in sc.sources]).reshape(-1, 2)
