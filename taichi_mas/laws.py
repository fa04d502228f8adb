"""Control laws written against the controller interface (taichi_mas.controllers,
docs/model.md §14), in NumPy over the whole batch at once.

``CVT`` is the built-in law (docs/model.md §6-7) written again from the
observation alone: the test that the interface is complete is that it
reproduces the built-in run (tests/test_controllers.py).
"""

from __future__ import annotations

import math

import numpy as np

MASS_EPS = 1e-12  # a cell of less density mass has no centroid: the robot's own position (cells.MASS_EPS)


def cell_index(obs) -> tuple[np.ndarray, np.ndarray]:
    """(cell index + member * R, sensor index) of every (sensor, cell)
    pair: one per sensor with exact cells, one per cell holding it with
    Gabriel cells (obs.cells)."""
    B, S = obs.readings.shape
    R = obs.robot_xy.shape[1]
    if obs.cells is None:
        held = obs.labels >= 0  # -1: before the member's first cell update, a sensor is in no cell
        sensor = np.broadcast_to(np.arange(S), (B, S))
        member = np.broadcast_to(np.arange(B)[:, None], (B, S))
        return (obs.labels + member * R)[held], (sensor + member * S)[held]
    held = obs.cells >= 0
    member = np.broadcast_to(np.arange(B)[:, None, None], obs.cells.shape)
    sensor = np.broadcast_to(np.arange(S)[None, :, None], obs.cells.shape)
    return (obs.cells + member * R)[held], (sensor + member * S)[held]


def cell_sums(obs, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sum of values (B, S) over each cell's sensors, the cell's sensor count), both (B, R)."""
    B, R = obs.robot_xy.shape[:2]
    cell, sensor = cell_index(obs)
    total = np.bincount(cell, weights=values.ravel()[sensor], minlength=B * R).reshape(B, R)
    count = np.bincount(cell, minlength=B * R).reshape(B, R)
    return total, count


def centroids(obs, density: np.ndarray) -> np.ndarray:
    """Each cell's centroid under density (B, S), (B, R, 2); the robot's
    position where the cell's density mass is below MASS_EPS."""
    q = obs.sensor_xy
    m, _ = cell_sums(obs, density)
    mx, _ = cell_sums(obs, density * q[None, :, 0])
    my, _ = cell_sums(obs, density * q[None, :, 1])
    ok = m > MASS_EPS
    safe = np.where(ok, m, 1.0)
    return np.where(ok[..., None], np.stack([mx / safe, my / safe], axis=-1), obs.robot_xy)


def mean_reading(obs) -> np.ndarray:
    """Each cell's mean reading (B, R), 0 for a cell without sensors."""
    total, count = cell_sums(obs, obs.readings)
    return np.where(count > 0, total / np.maximum(count, 1), 0.0)


class CVT:
    """The paper's law: steer to the centroid of the cell under the density
    max(reading, 0); release K_c times the cell's mean reading, at least 0."""

    def update(self, obs):
        return {"target": centroids(obs, np.maximum(obs.readings, 0.0))}

    def release(self, obs):
        return np.maximum(0.0, obs.K_c[:, None] * mean_reading(obs))


class PIRelease:
    """CVT targets with a proportional-integral release law (docs/model.md §14):

        u_i = max(0, K_c m_i + K_i I_i),   I_i <- max(0, I_i + m_i dt)

    m_i is the mean reading of robot i's cell this step (the paper's
    proportional law, K_c = control.K_c) and I_i its running integral over
    the steps from t_react on, held at >= 0 so that a cell that went
    negative (overdosed) does not bank a debt that would hold the release
    at 0 long after (the integrator clamped at 0, a simple anti-windup).
    K_i [mass/s per unit concentration and second] is [control.params] K_i."""

    def __init__(self, K_i: float):
        if isinstance(K_i, bool) or not isinstance(K_i, (int, float)) or not math.isfinite(K_i) or K_i < 0:
            raise ValueError(f"K_i = {K_i!r} must be a finite number >= 0")
        self.K_i = float(K_i)
        self.integral = None  # (B, R)

    def reset(self, obs):
        self.integral = np.zeros(obs.robot_xy.shape[:2])

    def update(self, obs):
        return {"target": centroids(obs, np.maximum(obs.readings, 0.0))}

    def release(self, obs):
        m = mean_reading(obs)
        if self.integral is None:
            self.reset(obs)
        # the members past t_react integrate; the others hold 0 (robots idle)
        self.integral = np.where(obs.active[:, None], np.maximum(0.0, self.integral + m * obs.dt), 0.0)
        return np.maximum(0.0, obs.K_c[:, None] * m + self.K_i * self.integral)


class AboveBand:
    """Steer to the centroid of the pollution above the safe band only,
    density max(reading - safe_max, 0) (docs/model.md §14): a cell whose
    sensors all read safe has no mass, and its robot holds its place (the
    cell's centroid is then the robot's own position). The release is the
    built-in law (no release() here), K_c times the cell's mean reading."""

    def update(self, obs):
        return {"target": centroids(obs, np.maximum(obs.readings - obs.safe_band[:, 1:2], 0.0))}
