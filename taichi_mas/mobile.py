"""Sensors that move (docs/model.md §5.1).

A group of sensors (config ``[[sensors.groups]]``) either follows a waypoint
path, keeping its shape (its first sensor goes to each waypoint in turn at
``speed``, the others keep their offsets from it), or is steered: each sensor
a unit-mass double integrator under the robots' PD law toward the
``sensor_target`` a controller returns (docs/model.md §14). The layout's own
sensors stay put.

A batch shares one set of sensors (simulation.BATCH_RULE), so they move once
per step for the whole batch, in item 6 of the step with the robots
(docs/model.md §11): the positions of step n+1 are ready before its
readings. Each moved sensor's bilinear stencil is computed again there, by
the rule of bilinear_stencil, as at set-up.
"""


import numpy as np
import taichi as ti

from . import fields, motion
from .layouts import group_points, layout_positions, sensor_positions, sensors_move
from .motion import vec2

# st.sensor_par's columns: speed, then k_p, k_v, a_max of a steered group
G_SPEED, G_KP, G_KV, G_AMAX = range(4)
SNAP = 1e-9  # within this fraction of a spacing of a node, a sensor reads the node (bilinear_stencil)


def shape_of(sc) -> dict:
    """The Shape entries of a batch's moving sensors (all 0 / False when none move)."""
    if not sensors_move(sc):
        return dict(moving_sensors=False, n_sensor_groups=0, max_sensor_wp=1)
    groups = sc.sensors.groups
    return dict(moving_sensors=True, n_sensor_groups=len(groups),
                max_sensor_wp=max(1 + len(g.waypoints) for g in groups))


def group_of(sc) -> np.ndarray:
    """(S,) each sensor's group in sensors.groups, -1 for the layout's."""
    sizes = [len(layout_positions(sc))] + [len(group_points(g)) for g in sc.sensors.groups]
    return np.repeat(np.arange(-1, len(sc.sensors.groups), dtype=np.int32), sizes)


def tables(sc, ns: int, G: int, M: int) -> dict:
    """The arrays upload() takes: each sensor's group (-1: the layout's) and
    start, each group's path (its first sensor's start, then its waypoints)
    and constants."""
    q = sensor_positions(sc)
    home = np.zeros((ns, 2))
    home[:len(q)] = q
    group = np.full(ns, -1, dtype=np.int32)
    group[:len(q)] = group_of(sc)
    wp = np.zeros((1, G, M, 2))
    nwp = np.ones((1, G), dtype=np.int32)
    par = np.zeros((G, 4))
    steer = np.zeros(G, dtype=np.int32)
    for k, g in enumerate(sc.sensors.groups):
        path = [group_points(g)[0], *g.waypoints]
        wp[0, k, :len(path)] = path
        nwp[0, k] = len(path)
        par[k] = (g.speed, g.k_p, g.k_v, g.a_max)
        steer[k] = int(g.steer == "controller")
    return dict(home=home, group=group, wp=wp, nwp=nwp, par=par, steer=steer)


@ti.kernel
def upload(st: ti.template(), home: ti.types.ndarray(), group: ti.types.ndarray(), wp: ti.types.ndarray(),
           nwp: ti.types.ndarray(), par: ti.types.ndarray(), steer: ti.types.ndarray()):
    """The groups' tables; every moving sensor at rest, its target its start
    (the layout's sensors, group -1, never read theirs)."""
    for c in range(ti.static(fields.threads(st.n_sensors))):  # chunks past a Vulkan dispatch (fields.py)
        lo, hi = fields.chunk(c, st.n_sensors)
        for s in range(lo, hi):
            st.sensor_group[s] = group[s]
            for a in ti.static(range(2)):
                st.sensor_home[s, a] = home[s, a]
                st.sensor_goal[s, a] = home[s, a]
                st.sensor_v[s, a] = 0.0
    for k, m, a in ti.ndrange(st.sensor_wp.shape[1], st.sensor_wp.shape[2], 2):
        st.sensor_wp[0, k, m, a] = wp[0, k, m, a]
    for k in range(st.sensor_wp.shape[1]):
        st.sensor_nwp[0, k] = nwp[0, k]
        st.sensor_steer[k] = steer[k]
        for c in ti.static(range(4)):
            st.sensor_par[k, c] = par[k, c]


@ti.func
def bilinear_stencil(qx, qy, hx, hy, nx, ny):
    """(i0, j0, tx, ty): the base node of the grid cell around (qx, qy) and
    the point's fractions across it (docs/model.md §5), a point within SNAP
    of a spacing of a node snapped onto it, so that it reads that node
    exactly. The one rule of the sensors' stencils: set-up (stencils) and
    moving sensors (stencil) both call it; reference/network.py is its twin."""
    snap = ti.f64(SNAP)  # not the run's float type: an f32 run would round 1e-9 to 9.99999972e-10
    fx = qx / hx
    fy = qy / hy
    i0 = ti.min(ti.max(ti.cast(ti.floor(fx + snap), ti.i32), 0), nx - 2)
    j0 = ti.min(ti.max(ti.cast(ti.floor(fy + snap), ti.i32), 0), ny - 2)
    tx = ti.min(ti.max(fx - ti.cast(i0, ti.f64), 0.0), 1.0)
    ty = ti.min(ti.max(fy - ti.cast(j0, ti.f64), 0.0), 1.0)
    if ti.abs(tx) < snap:
        tx = 0.0
    if ti.abs(ty) < snap:
        ty = 0.0
    if ti.abs(tx - 1.0) < snap:
        tx = 1.0
    if ti.abs(ty - 1.0) < snap:
        ty = 1.0
    return i0, j0, tx, ty


@ti.func
def stencil(st: ti.template(), s, q):
    """Sensor s's stencil at q (member 0's spacing, as set-up uses the
    batch's first scenario)."""
    i0, j0, tx, ty = bilinear_stencil(q[0], q[1], st.par[0].hx, st.par[0].hy, st.nx, st.ny)
    st.sensor_ij[s, 0] = i0
    st.sensor_ij[s, 1] = j0
    st.sensor_t[s, 0] = tx
    st.sensor_t[s, 1] = ty


@ti.kernel
def _stencils(q: ti.types.ndarray(), ij: ti.types.ndarray(), t: ti.types.ndarray(), hx: ti.f64, hy: ti.f64,
              nx: ti.i32, ny: ti.i32):
    for s in range(q.shape[0]):
        i0, j0, tx, ty = bilinear_stencil(q[s, 0], q[s, 1], hx, hy, nx, ny)
        ij[s, 0] = i0
        ij[s, 1] = j0
        t[s, 0] = tx
        t[s, 1] = ty


def stencils(sc, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The sensors' stencils at q (n, 2) on sc's grid: (n, 2) int32 base
    nodes and (n, 2) fractions, by bilinear_stencil (needs runtime.init)."""
    q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 2)
    ij = np.zeros((len(q), 2), dtype=np.int32)
    t = np.zeros((len(q), 2))
    if len(q):
        _stencils(q, ij, t, sc.hx, sc.hy, sc.grid.nx, sc.grid.ny)
    return ij, t


@ti.kernel
def move(st: ti.template(), n: ti.i32, dry: ti.i32):
    """Every moving sensor from step n to step n+1 (dry: compute, store
    nothing; the warm-up compiles with it). A path group's sensor is at its
    start plus the displacement of the group's path at t_{n+1}; a steered
    one takes the robots' step (motion.saturate, motion.integrate)."""
    dt = st.par[0].dt
    t = (n + 1) * dt
    for c in range(ti.static(fields.threads(st.n_sensors))):  # chunks past a Vulkan dispatch (fields.py)
        lo, hi = fields.chunk(c, st.n_sensors)
        for s in range(lo, hi):
            g = st.sensor_group[s]
            if g >= 0:
                q = vec2(st.sensor_q[s, 0], st.sensor_q[s, 1])
                q_new = q
                v_new = vec2(st.sensor_v[s, 0], st.sensor_v[s, 1])
                if st.sensor_steer[g] == 0:
                    p, _ = motion.path_state(st.sensor_wp, st.sensor_nwp, st.sensor_par[g, G_SPEED], 0, g, t)
                    start = vec2(st.sensor_wp[0, g, 0, 0], st.sensor_wp[0, g, 0, 1])
                    q_new = vec2(st.sensor_home[s, 0], st.sensor_home[s, 1]) + (p - start)
                else:
                    goal = vec2(st.sensor_goal[s, 0], st.sensor_goal[s, 1])
                    f = motion.pd_force(q, v_new, goal, st.sensor_par[g, G_KP], st.sensor_par[g, G_KV])
                    f = motion.saturate(f, st.sensor_par[g, G_AMAX])
                    q_new, v_new = motion.integrate(q, v_new, f, dt, st.par[0].lx, st.par[0].ly)
                if dry == 0:
                    st.sensor_v[s, 0] = v_new[0]
                    st.sensor_v[s, 1] = v_new[1]
                    if q_new[0] != q[0] or q_new[1] != q[1]:  # a sensor at rest keeps its stencil as set up
                        st.sensor_q[s, 0] = q_new[0]
                        st.sensor_q[s, 1] = q_new[1]
                        stencil(st, s, q_new)


def set_targets(st, target: np.ndarray) -> None:
    """The steered sensors' targets, (S, 2) (the other rows are not read)."""
    full = np.zeros(st.sensor_goal.shape)
    full[:len(target)] = target
    fields.from_numpy(st.sensor_goal, full)


def positions(st) -> np.ndarray:
    """(S, 2) where the sensors are now."""
    return fields.to_numpy(st.sensor_q)[:st.n_sensors].astype(np.float64)


def steered(sc) -> np.ndarray:
    """(S,) bool: the sensors a controller steers."""
    # one flag per group, then False, which group -1 (the layout's sensors) picks
    flags = np.array([g.steer == "controller" for g in sc.sensors.groups] + [False])
    return flags[group_of(sc)]
