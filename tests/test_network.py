"""Sensors, cells, centroids, release, robot dynamics and the repulsive field."""

import math

import numpy as np
import pytest
import taichi as ti

from taichi_mas import config, engine, motion
from taichi_mas.simulation import Simulation
from taichi_mas.reference import centroids, nearest_labels, repulsive_potential

CASES_SEED = 11  # the layouts of _cases(); a fresh generator per call, so no test's data depends on another's
N_ROBOTS = 24
N_SENSORS = 400


def _layout_scenario(tmp_path, sensors, robots, field, model="exact", R=1e9, **extra):
    np.save(tmp_path / "ic.npy", field)
    d = {
        "grid": {"nx": 31, "ny": 31},
        "time": {"T": 0.01, "dt": 0.002},
        "initial": {"type": "file", "path": str(tmp_path / "ic.npy")},
        "sensors": {"layout": "list", "points": sensors.tolist()},
        "robots": {"positions": robots.tolist(), "t_react": 0.0},
        "control": {"K_c": 0.1, "period": 0.002},
        "voronoi": {"model": model, "comm_radius": R},
    }
    for k, v in extra.items():
        d.setdefault(k, {}).update(v)
    return config.from_dict(d)


def _cases(seed: int = CASES_SEED):
    """(name, sensors, robots, field): random, ties, robots on sensors, empty and zero-mass cells."""
    rng = np.random.default_rng(seed)
    x = np.arange(31) / 30
    smooth = np.sin(3 * x)[:, None] * np.cos(2 * x)[None, :]
    out = []
    q = rng.uniform(0, 1, (N_SENSORS, 2))
    p = rng.uniform(0, 1, (N_ROBOTS, 2))
    out.append(("random", q, p, smooth))
    # exact ties: dyadic coordinates make the squared distances exact, so a
    # sensor halfway between two robots is a true tie (it goes to the lower index)
    g = np.arange(1, 20) / 20
    q2 = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    q2 = np.concatenate([q2, rng.uniform(0, 1, (N_SENSORS - len(q2), 2))])
    far = rng.uniform(0, 1, (200, 2))
    far = far[np.hypot(far[:, 0] - 0.5, far[:, 1] - 0.5) > 0.3][:N_ROBOTS - 4]  # none nearer the centre
    p2 = np.array([[0.25, 0.5], [0.75, 0.5], [0.5, 0.25], [0.5, 0.75]] + far.tolist())
    out.append(("ties", q2, p2, smooth))
    # robots sitting on sensors; one robot far from every sensor (empty cell);
    # a field that is zero where some robots are (zero-mass cells)
    q3 = rng.uniform(0, 0.5, (N_SENSORS, 2))
    p3 = np.concatenate([q3[:N_ROBOTS - 1], [[0.99, 0.99]]])
    zero_half = smooth * (x[:, None] < 0.25)
    out.append(("on-sensors-empty-zero", q3, p3, zero_half))
    return out


def test_cases_are_the_same_whichever_tests_ran_before():
    for a, b in zip(_cases(), _cases()):
        assert a[0] == b[0] and all(np.array_equal(x, y) for x, y in zip(a[1:], b[1:]))


@pytest.mark.parametrize("name,q,p,field", _cases(), ids=[c[0] for c in _cases()])
def test_exact_cells_and_centroids_match_brute_force(tmp_path, name, q, p, field):
    sc = _layout_scenario(tmp_path, q, p, field)
    sim = Simulation(sc)
    sim.observe()
    labels = sim.labels()[0]
    assert np.array_equal(labels, nearest_labels(q, p))
    readings = sim.readings()[0]
    c = sim.robots()["centroid"][0]
    np.testing.assert_allclose(c, centroids(q, p, readings, labels), rtol=0, atol=1e-12)
    if name == "ties":
        # sensor (0.5, 0.5) is equidistant from robots 0..3: robot 0 owns it
        k = np.nonzero(np.all(q == 0.5, axis=1))[0][0]
        assert labels[k] == 0
    if name == "on-sensors-empty-zero":
        assert np.all(c[-1] == p[-1])  # empty cell: stays
        massless = [i for i in range(N_ROBOTS) if np.maximum(readings[labels == i], 0).sum() <= 1e-12]
        assert massless and all(np.all(c[i] == p[i]) for i in massless)


def test_release_is_the_clamped_cell_mean(tmp_path):
    q, p, field = _cases()[0][1:]
    sc = _layout_scenario(tmp_path, q, p, field)
    sim = Simulation(sc)
    sim.observe()
    labels, r = sim.labels()[0], sim.readings()[0]
    u = sim.robots()["release"][0]
    # docs/model.md §7: u_i = max(0, K_c * mean reading of cell i), 0 for an empty cell
    for i in range(N_ROBOTS):
        cell = r[labels == i]
        want = max(0.0, 0.1 * cell.mean()) if len(cell) else 0.0
        assert u[i] == pytest.approx(want, rel=1e-12, abs=1e-15)


def gabriel_twin(p, R):
    """Neighbours from the definition: j heard by i, and no other heard robot
    strictly inside the disk with diameter p_i p_j. O(n^3)."""
    n = len(p)
    nb = []
    for i in range(n):
        heard = [j for j in range(n) if j != i and np.sum((p[j] - p[i]) ** 2) <= R[i] ** 2]
        mine = set()
        for j in heard:
            m = 0.5 * (p[i] + p[j])
            r2 = 0.25 * np.sum((p[j] - p[i]) ** 2)
            if not any(np.sum((p[k] - m) ** 2) < r2 for k in heard if k != j):
                mine.add(j)
        nb.append(mine)
    return nb


def _gabriel_state(sim):
    st = sim.st
    n = sim.shape.n_robots
    nn = st.n_neighbour.to_numpy()[0, :n]
    nbr = st.neighbour.to_numpy()[0]
    nm = st.n_member.to_numpy()[0]
    mem = st.member.to_numpy()[0]
    return ([set(nbr[i, :nn[i]].tolist()) for i in range(n)],
            [set(mem[s, :nm[s]].tolist()) for s in range(sim.shape.n_sensors)])


@pytest.mark.parametrize("R", [0.3, 0.6, 5.0])
def test_gabriel_neighbours_match_definition(tmp_path, R):
    q, p, field = _cases()[0][1:]
    sc = _layout_scenario(tmp_path, q, p, field, model="gabriel", R=R,
                          voronoi={"max_overlap": N_ROBOTS, "max_neighbours": N_ROBOTS - 1})
    sim = Simulation(sc)
    sim.observe()
    nb, members = _gabriel_state(sim)
    assert nb == gabriel_twin(p, [R] * len(p))
    labels = nearest_labels(q, p)
    overlap = np.mean([len(m) > 1 for m in members])
    assert sim.st.overlap.to_numpy()[0] == pytest.approx(overlap)
    if R == 5.0:
        # a radius beyond the domain: every robot hears all, the Gabriel graph
        # is a subgraph of the Delaunay graph, so each cell contains the exact one
        assert all(labels[s] in members[s] for s in range(len(q)))


def test_gabriel_cells_equal_exact_for_paper_start():
    sc = config.load("configs/paper_icma05.toml", ["voronoi.model=gabriel", "robots.t_react=0"])
    sim = Simulation(sc)
    sim.observe()
    _, members = _gabriel_state(sim)
    labels = sim.labels()[0]
    assert all(members[s] == {labels[s]} for s in range(len(labels)))
    assert sim.st.overlap.to_numpy()[0] == 0.0


def test_lloyd_uniform_density_reaches_quadrant_centres():
    # uniform density on the 29 x 29 sensor mesh: the CVT of 4 generators is
    # the 4 quadrants, centroids (0.25|0.75, 0.25|0.75) up to the mesh's
    # discreteness; the discrete Lloyd cost never rises (Du, Faber, Gunzburger)
    sc = config.load("configs/paper_icma05.toml", ["robots.t_react=0", "control.K_c=0", "initial.type=gaussian",
                                                    "initial.sigma=1e9", "initial.amplitude=1"])
    q = Simulation(sc).sensor_positions
    sim = Simulation(sc)
    p = np.array([[0.1, 0.2], [0.15, 0.3], [0.3, 0.1], [0.2, 0.25]])
    costs = []
    for _ in range(40):
        sim.set_robot_positions(p[None])
        sim.observe()
        lab = sim.labels()[0]
        costs.append(sum(np.sum((q[lab == i] - p[i]) ** 2) for i in range(4)))
        p = sim.robots()["centroid"][0]
    assert all(b <= a + 1e-12 for a, b in zip(costs, costs[1:]))
    want = np.array([[0.25, 0.25], [0.25, 0.75], [0.75, 0.25], [0.75, 0.75]])
    got = p[np.lexsort((p[:, 1], p[:, 0]))]
    assert np.max(np.abs(got - want)) < 1 / 30


@ti.kernel
def _force(p: ti.types.vector(2, ti.f64), v: ti.types.vector(2, ti.f64), po: ti.types.vector(2, ti.f64),
           vo: ti.types.vector(2, ti.f64), r: ti.f64, rho_0: ti.f64, eta: ti.f64, a_max: ti.f64) -> ti.types.vector(3, ti.f64):
    f, un = motion.repulsive_force(p, v, po, vo, r, rho_0, eta, a_max)
    return ti.Vector([f[0], f[1], ti.cast(un, ti.f64)])


def force(p, v, po, vo=(0, 0), r=0.0, rho_0=0.05, eta=0.04, a_max=1.0):
    out = _force(ti.Vector(p), ti.Vector(v), ti.Vector(po), ti.Vector(vo), r, rho_0, eta, a_max)
    return np.array(out[:2]), int(out[2])


def test_repulsive_force_hand_values():
    # robot at 0 moving (0.2, 0.1), obstacle at rest at (0.06, 0): v_RO = 0.2,
    # rho_m = 0.2^2 / 2 = 0.02, gap = 0.06 - 0.02 = 0.04 < rho_0;
    # F1 = -0.04/0.04^2 * (1 + 0.2) n = (-30, 0);
    # v_perp = 0.1 along +y: F2 = 0.04*0.2*0.1 / (0.06*1*0.04^2) = 8.3333...
    f, un = force((0, 0), (0.2, 0.1), (0.06, 0))
    np.testing.assert_allclose(f, [-30.0, 0.04 * 0.2 * 0.1 / (0.06 * 0.04 ** 2)], rtol=1e-12)
    assert un == 0
    # outside the influence range: obstacle at (0.1, 0): gap = 0.08 >= 0.05
    assert np.all(force((0, 0), (0.2, 0.1), (0.1, 0))[0] == 0)
    # moving away: v_RO < 0
    assert np.all(force((0, 0), (-0.2, 0.1), (0.06, 0))[0] == 0)
    # collision unavoidable: v_RO = 1, rho_m = 0.5 > 0.1 = rho_s: full braking
    f, un = force((0, 0), (1.0, 0.0), (0.1, 0))
    assert np.allclose(f, [-1.0, 0.0]) and un == 1
    # a moving obstacle counts through the relative velocity, a radius through rho_s
    f1, _ = force((0, 0), (0.3, 0.1), (0.07, 0), vo=(0.1, 0.0), r=0.01)
    f2, _ = force((0, 0), (0.2, 0.1), (0.07, 0), vo=(0.0, 0.0), r=0.01)
    np.testing.assert_allclose(f1, [-30.0, 0.04 * 0.2 * 0.1 / (0.07 * 0.04 ** 2)], rtol=1e-12)
    np.testing.assert_allclose(f1, f2, rtol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_repulsive_force_is_minus_gradient(seed):
    # docs/model.md §9: F_rep = -(grad_p U + grad_v U), by central differences on U
    rng = np.random.default_rng(seed)
    while True:
        p = rng.uniform(0.4, 0.6, 2)
        po = p + rng.uniform(-0.07, 0.07, 2)
        v = rng.uniform(-0.3, 0.3, 2)
        vo = rng.uniform(-0.1, 0.1, 2)
        if repulsive_potential(p, v, po, vo, 0.005, 0.05, 0.04, 1.0) > 0:
            break
    h = 1e-7
    grad = np.zeros(2)
    for k in range(2):
        e = np.eye(2)[k] * h
        U = lambda dp, dv: repulsive_potential(p + dp, v + dv, po, vo, 0.005, 0.05, 0.04, 1.0)  # noqa: E731
        grad[k] = (U(e, 0) - U(-e, 0)) / (2 * h) + (U(0, e) - U(0, -e)) / (2 * h)
    f, _ = force(tuple(p), tuple(v), tuple(po), tuple(vo), r=0.005)
    np.testing.assert_allclose(f, -grad, rtol=1e-5)


def _robot_run(**over):
    sets = [f"{k}={v}" for k, v in over.items()]
    sc = config.load("configs/paper_icma05.toml", ["time.T=0.4"] + sets)
    sim = Simulation(sc).run()
    return sc, sim.series()


def test_idle_before_react_then_saturated_motion():
    sc, rows = _robot_run()
    x1 = rows[:, engine.N_BASE + engine.R_X]
    vx = rows[:, engine.N_BASE + engine.R_VX]
    vy = rows[:, engine.N_BASE + engine.R_VY]
    u = rows[:, engine.N_BASE + engine.R_U]
    k = sc.react_step  # 100: t = 0.2 s
    assert np.all(x1[:k + 1] == 0.33) and np.all(u[:k] == 0.0)  # idle, no release
    assert x1[k + 2] != 0.33 and u[k] > 0
    # |F| <= a_max: the speed gained in one step is at most a_max * dt
    dv = np.hypot(np.diff(vx), np.diff(vy))
    assert np.all(dv <= sc.robots.a_max * sc.time.dt * (1 + 1e-12))
    # with k_p = 3 and a far target the force saturates: the first active step gains exactly a_max * dt
    _, rows_far = _robot_run(**{"robots.k_p": 1000.0})
    vxf = rows_far[:, engine.N_BASE + engine.R_VX]
    vyf = rows_far[:, engine.N_BASE + engine.R_VY]
    assert math.hypot(vxf[k + 1], vyf[k + 1]) == pytest.approx(sc.robots.a_max * sc.time.dt, rel=1e-12)


def test_uniform_and_uncontrolled_robots_stay():
    for mode in ("uniform", "uncontrolled"):
        _, rows = _robot_run(**{"control.mode": mode})
        xs = rows[:, engine.N_BASE:engine.N_BASE + 4 * engine.N_PER_ROBOT:engine.N_PER_ROBOT]
        assert np.all(xs == xs[0])
        u = rows[:, engine.N_BASE + engine.R_U]
        assert (np.any(u > 0)) == (mode == "uniform")


def test_domain_clamp_zeroes_wall_velocity():
    # robot 3 is pulled hard (k_p = 200, a_max = 5) toward a peak on the x = 1
    # wall; it overshoots into the wall, where the clamp holds it at x = 1
    # with no velocity into the wall
    sc = config.load("configs/paper_icma05.toml", [
        "time.T=1.0", "robots.t_react=0", "robots.k_p=200", "robots.a_max=5", "control.K_c=0",
        "initial.type=gaussian", "initial.center=[1.0, 0.35]", "initial.sigma=0.04", "sources.0.strength=0",
        "robots.positions=[[0.1, 0.1], [0.1, 0.9], [0.8, 0.35], [0.5, 0.9]]"])
    rows = Simulation(sc).run().series()
    base = engine.N_BASE + 2 * engine.N_PER_ROBOT
    x, vx = rows[:, base + engine.R_X], rows[:, base + engine.R_VX]
    hit = np.nonzero(x == 1.0)[0]
    assert x.max() == 1.0 and len(hit) > 0
    assert np.all(vx[hit] <= 0.0)


def test_sensor_noise_is_seeded_gaussian():
    # readings = bilinear rho + N(0, sd^2), fixed by (seed, step, sensor):
    # over 841 sensors the sample std is within 4 standard errors
    # (sd / sqrt(2 * 841) each) of sd, the mean within 4 sd / sqrt(841) of 0
    sd = 1e-3
    base = ["time.T=0.01", "sources.0.strength=0", f"sensors.noise_std={sd}"]
    a = Simulation(config.load("configs/paper_icma05.toml", base + ["sensors.noise_seed=1"]))
    a.observe()
    r1 = a.readings()[0]  # the field is 0: the reading is the noise
    assert abs(r1.std() - sd) < 4 * sd / math.sqrt(2 * 841)
    assert abs(r1.mean()) < 4 * sd / math.sqrt(841)
    b = Simulation(config.load("configs/paper_icma05.toml", base + ["sensors.noise_seed=1"]))
    b.observe()
    assert np.array_equal(b.readings()[0], r1)
    c = Simulation(config.load("configs/paper_icma05.toml", base + ["sensors.noise_seed=2"]))
    c.observe()
    assert not np.any(c.readings()[0] == r1)
