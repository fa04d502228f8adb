"""The binned cell update (taichi_mas.binning) against brute-force twins.

Expected values come from: a NumPy twin that compares every sensor with
every robot (labels: ties to the lower index, as np.argmin), np.bincount
sums in f64 (masses, centroids, counts, reading sums), an O(n^3) check of
the Gabriel definition (docs/model.md §6), and the plain kernels of engine.py
(cells.nearest_robot, cells.gabriel_robot), which must agree to the bit.
"""

from pathlib import Path

import numpy as np
import pytest

from taichi_mas import binning, config, engine
from taichi_mas.simulation import Simulation

SKEWED = Path(__file__).with_name("data") / "skewed.toml"

# one shape for the exact-cell cases: 2 members, 900 sensors, 60 robots
N_SENSORS, N_ROBOTS = 900, 60


def scenario(n_sensors=N_SENSORS, n_robots=N_ROBOTS, model="exact", comm_radius=None, **extra):
    rng = np.random.default_rng(0)
    d = {
        "grid": {"nx": 31, "ny": 31},
        "time": {"T": 0.02, "dt": 0.01},
        "sensors": {"layout": "list", "points": rng.uniform(0, 1, (n_sensors, 2)).tolist()},
        "robots": {"layout": "list", "positions": rng.uniform(0, 1, (n_robots, 2)).tolist(), "t_react": 0.0},
        "control": {"period": 0.01},
        "voronoi": {"model": model},
        "run": {"engine": "parallel"},
    }
    if comm_radius is not None:
        d["voronoi"]["comm_radius"] = comm_radius
    for k, v in extra.items():
        d.setdefault(k, {}).update(v)
    return config.from_dict(d)


@pytest.fixture(scope="module")
def exact_sim():
    return Simulation([scenario(), scenario()])


def twin(q, p, reading):
    """Labels, counts, centroids and reading sums by brute force."""
    d = ((q[:, None, :] - p[None, :, :]) ** 2).sum(-1)
    lab = np.argmin(d, axis=1)  # the first minimum: the lower index
    n = len(p)
    phi = np.maximum(reading, 0.0)
    m = np.bincount(lab, phi, minlength=n)
    c = p.copy()
    ok = m > 1e-12
    c[ok, 0] = np.bincount(lab, phi * q[:, 0], minlength=n)[ok] / m[ok]
    c[ok, 1] = np.bincount(lab, phi * q[:, 1], minlength=n)[ok] / m[ok]
    return lab, np.bincount(lab, minlength=n), c, np.bincount(lab, reading, minlength=n)


def load(sim, q, p, reading):
    st = sim.st
    st.sensor_q.from_numpy(q)
    st.pos.from_numpy(p)
    st.reading.from_numpy(reading.astype(st.reading.to_numpy().dtype))
    binning.refresh(st)


def outputs(st):
    return {k: getattr(st, k).to_numpy() for k in
            ("label", "cell_count", "centroid", "cell_sum", "cell_acc", "n_member", "member",
             "n_neighbour", "neighbour", "cell_radius", "n_vertex", "poly", "poly_side", "overflow")}


def layout(name, rng):
    """(sensor positions, robot positions of 2 members, readings of 2 members)."""
    S, R = N_SENSORS, N_ROBOTS
    q = rng.uniform(0, 1, (S, 2))
    p = rng.uniform(0, 1, (2, R, 2))
    reading = rng.uniform(-0.2, 1.0, (2, S))
    if name == "robots_on_sensors":
        p[0] = q[rng.choice(S, R, replace=False)]
        p[1] = q[:R]
    elif name == "exact_ties":
        # dyadic coordinates: every distance is exact, so sensors on a
        # bisector tie exactly; member 1 also has coincident robots
        g = np.arange(30) / 32  # the lattice's bisectors x = i/16, y = j/8 pass through sensors
        q = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)[:S]
        lat = np.stack(np.meshgrid((2 * np.arange(10) + 1) / 32, (2 * np.arange(6) + 1) / 16), -1).reshape(-1, 2)
        p[0] = lat[:R]
        p[1] = np.repeat(lat[:R // 2], 2, axis=0)
        reading = np.round(reading * 64) / 64
    elif name == "outside_hull":
        # sensors in a small square; robots over and outside the domain
        q = 0.4 + 0.2 * q
        p[0] = rng.uniform(-3.0, 4.0, (R, 2))
        p[1, :, 0] = np.linspace(-50.0, 60.0, R)
        p[1, :, 1] = 0.5
    elif name == "clustered":
        # far closer together than a grid cell: long candidate lists
        p[0] = 0.7 + 1e-4 * rng.uniform(0, 1, (R, 2))
        p[1, : R // 2] = 0.2 + 1e-6 * rng.uniform(0, 1, (R // 2, 2))
        p[1, R // 2:] = 0.9 + 1e-6 * rng.uniform(0, 1, (R - R // 2, 2))
    elif name == "empty_cells_zero_mass":
        # robots far off own no sensor; readings <= 0 on half the domain give zero-mass cells
        p[0, : R // 2] = rng.uniform(5.0, 6.0, (R // 2, 2))
        reading[:, q[:, 0] < 0.5] = -np.abs(reading[:, q[:, 0] < 0.5])
        reading[1] = -1.0
    elif name == "sensors_on_a_line":
        q[:, 1] = 0.25
    return q, p, reading


LAYOUTS = ["random", "robots_on_sensors", "exact_ties", "outside_hull", "clustered",
           "empty_cells_zero_mass", "sensors_on_a_line"]


@pytest.mark.parametrize("name", LAYOUTS)
def test_exact_cells_equal_brute_force(exact_sim, name):
    q, p, reading = layout(name, np.random.default_rng(LAYOUTS.index(name)))
    load(exact_sim, q, p, reading)
    st = exact_sim.st
    binning.update_cells(st, 0)
    got = outputs(st)
    for b in range(2):
        lab, count, c, csum = twin(q, p[b], reading[b])
        np.testing.assert_array_equal(got["label"][b], lab)
        np.testing.assert_array_equal(got["cell_count"][b], count)
        # f64 sums in another order: a few ulps of the coordinates' scale
        scale = np.abs(p[b]).max() + 1.0
        np.testing.assert_allclose(got["centroid"][b], c, rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(got["cell_sum"][b], csum, rtol=0, atol=1e-12)
    if name == "clustered":
        # the long-list paths ran: lists in the shared part, cells whose
        # gathered list overflowed (their tiles searched the grid)
        bn = binning.binner(st)
        assert (bn.cstart.to_numpy() >= bn.cs.fixed).any()
        assert (bn.sup_len.to_numpy() < 0).any()
    if name == "exact_ties":
        # the layout really has ties: sensors with two nearest robots
        d = ((q[:, None, :] - p[0][None]) ** 2).sum(-1)
        assert np.count_nonzero(np.sort(d, 1)[:, 0] == np.sort(d, 1)[:, 1]) > 20
    # the plain kernel (cells.nearest_robot etc.) gives the same labels and counts
    engine.cells_parallel(st, 0)
    ref = outputs(st)
    np.testing.assert_array_equal(ref["label"], got["label"])
    np.testing.assert_array_equal(ref["cell_count"], got["cell_count"])


def test_stale_layout_still_exact(exact_sim):
    # sensors moved without refresh(): each falls outside its tile's box and
    # scans every robot, so the labels stay exact
    rng = np.random.default_rng(7)
    q, p, reading = layout("random", rng)
    load(exact_sim, q, p, reading)
    q2 = rng.uniform(0, 1, q.shape)
    exact_sim.st.sensor_q.from_numpy(q2)
    binning.update_cells(exact_sim.st, 0)
    for b in range(2):
        np.testing.assert_array_equal(exact_sim.st.label.to_numpy()[b], twin(q2, p[b], reading[b])[0])


def gabriel_twin(p, R):
    """Neighbour sets straight from docs/model.md §6: j within R_i, no other heard
    robot strictly inside the disk on p_i p_j. O(n^3)."""
    n = len(p)
    out = []
    for i in range(n):
        nb = []
        for j in range(n):
            if j == i or ((p[j] - p[i]) ** 2).sum() > R[i] ** 2:
                continue
            m = 0.5 * (p[i] + p[j])
            rad2 = 0.25 * ((p[j] - p[i]) ** 2).sum()
            if not any(k != i and k != j and ((p[k] - p[i]) ** 2).sum() <= R[i] ** 2
                       and ((p[k] - m) ** 2).sum() < rad2 for k in range(n)):
                nb.append(j)
        out.append(nb)
    return out


@pytest.mark.parametrize("radius", [0.3, float("inf")])
def test_gabriel_cells_equal_plain_kernel(radius):
    sc = scenario(n_sensors=700, n_robots=30, model="gabriel", comm_radius=radius)
    sim = Simulation([sc, sc])
    st = sim.st
    rng = np.random.default_rng(3)
    q = rng.uniform(0, 1, (700, 2))
    p = rng.uniform(0, 1, (2, 30, 2))
    p[1, :10] = p[1, 10:20]  # coincident robots in member 1
    reading = rng.uniform(-0.2, 1.0, (2, 700))
    load(sim, q, p, reading)
    engine.cells_parallel(st, 0)
    ref = outputs(st)
    for k in ("neighbour", "n_neighbour", "cell_radius", "member", "n_member", "label", "cell_count",
              "centroid", "cell_sum", "poly", "n_vertex"):
        getattr(st, k).fill(-1)
    st.overflow.fill(0)
    binning.update_cells(st, 0)
    got = outputs(st)
    nn = got["n_neighbour"]
    for b in range(2):
        R = np.full(30, min(radius, 1e150))
        want = gabriel_twin(p[b], R)
        for i in range(30):
            assert sorted(got["neighbour"][b, i, :nn[b, i]].tolist()) == want[i]
    mask = np.arange(st.max_neighbours)[None, None, :] < nn[:, :, None]
    np.testing.assert_array_equal(np.where(mask, got["neighbour"], -1), np.where(mask, ref["neighbour"], -1))
    for k in ("n_neighbour", "cell_radius", "n_vertex", "n_member", "label", "cell_count", "overflow"):
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)
    for b in range(2):
        for i in range(30):
            side, nv = got["poly_side"][b, i], got["n_vertex"][b, i]
            np.testing.assert_array_equal(got["poly"][b, i, side, :nv], ref["poly"][b, i, side, :nv])
    mm = np.arange(st.max_overlap)[None, None, :] < got["n_member"][:, :, None]
    np.testing.assert_array_equal(np.where(mm, got["member"], -1), np.where(mm, ref["member"], -1))
    np.testing.assert_allclose(got["centroid"], ref["centroid"], rtol=0, atol=1e-13)
    np.testing.assert_allclose(got["cell_sum"], ref["cell_sum"], rtol=0, atol=1e-12)
    if radius < 1:
        assert (got["n_member"] > 1).any()  # the cells overlap: the overlap case is exercised


@pytest.mark.parametrize("model", ["exact", "gabriel"])
def test_parallel_engine_matches_fused(model):
    # the parallel driver (update_cells, tiled) against the fused one (cells.*
    # serially) on tests/data/skewed.toml: nx != ny and Lx != Ly, robots whose
    # centroids have c_x != c_y, Robin and Dirichlet walls, so a swapped axis
    # in either driver's cells or stencil moves its results (on the paper's
    # square it could pass). The sums' order differs, so the series agree to
    # round-off grown over the run, the labels exactly. 1e-12 absolute:
    # docs/model.md §12's promise between drivers (in domain units, and of
    # the sensor sum's peak, 0.92 here); measured 1.6e-15
    sc = config.load(SKEWED, [f"voronoi.model={model}", "voronoi.comm_radius=0.5"])
    assert sc.grid.nx != sc.grid.ny and sc.grid.Lx != sc.grid.Ly
    fused = Simulation(sc, engine_name="fused").run()
    s_f, lab_f, c_f = fused.series(), fused.labels(), fused.robots()["centroid"]
    par = Simulation(sc, engine_name="parallel").run()
    np.testing.assert_array_equal(par.labels(), lab_f)
    np.testing.assert_allclose(par.robots()["centroid"], c_f, rtol=0, atol=1e-12)
    np.testing.assert_allclose(par.series(), s_f, rtol=0, atol=1e-12)


def test_only_due_members_update(exact_sim):
    # engine.control_due per member: member 1 with period 2 skips step 1 and
    # keeps the cells of step 0, while its reading sums follow step 1's readings
    st = exact_sim.st
    rng = np.random.default_rng(11)
    q, p, reading = layout("random", rng)
    load(exact_sim, q, p, reading)
    binning.update_cells(st, 0)
    period = st.ipar.period_steps
    ip0 = period.to_numpy()
    ip = ip0.copy()
    ip[1] = 2
    period.from_numpy(ip)
    p2 = rng.uniform(0, 1, p.shape)
    reading2 = rng.uniform(-0.2, 1.0, reading.shape)
    load(exact_sim, q, p2, reading2)
    try:
        binning.update_cells(st, 1)
        lab = st.label.to_numpy()
        np.testing.assert_array_equal(lab[0], twin(q, p2[0], reading2[0])[0])
        old = twin(q, p[1], reading[1])[0]
        np.testing.assert_array_equal(lab[1], old)
        np.testing.assert_allclose(st.cell_sum.to_numpy()[1], np.bincount(old, reading2[1], minlength=N_ROBOTS),
                                   rtol=0, atol=1e-12)
    finally:
        period.from_numpy(ip0)
        binning.refresh(st)


def test_f32_field_sums_in_f64(f32):
    # 151^2 sensors in 16 cells, f32 readings: the sums run in f64, so the
    # centroids equal the f64 twin of the same (f32) readings to f64
    # round-off; an f32 sum of ~1400 terms would be off by ~1e-6
    sc = scenario(sensors={"layout": "nodes", "stride": 1, "points": []}, grid={"nx": 151, "ny": 151},
                  robots={"positions": np.random.default_rng(5).uniform(0, 1, (16, 2)).tolist()},
                  time={"T": 0.0002, "dt": 0.0001}, control={"period": 0.0001})
    sim = Simulation(sc)
    st = sim.st
    q = sim.sensor_positions
    p = st.pos.to_numpy()
    reading = np.random.default_rng(6).uniform(-0.1, 1.0, (1, len(q))).astype(np.float32)
    load(sim, q, p, reading)
    binning.update_cells(st, 0)
    lab, count, c, csum = twin(q, p[0], reading[0].astype(np.float64))
    np.testing.assert_array_equal(st.label.to_numpy()[0], lab)
    np.testing.assert_allclose(st.centroid.to_numpy()[0], c, rtol=0, atol=1e-14)
    np.testing.assert_allclose(st.cell_sum.to_numpy()[0], csum, rtol=1e-14, atol=0)
