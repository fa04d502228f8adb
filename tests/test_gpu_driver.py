"""The GPU driver (taichi_mas/drivers/gpu.py), run on the CPU backend, against the fused driver.

Its sums are tree sums (the cells' over their sorted sensor lists, the
sensor sum and the mass over blocks), where the fused driver adds one item
after another, so the two agree to round-off: 1e-12 of each quantity's
peak (robot columns: 1e-12 absolute) is a hundred times the largest
difference measured (1.7e-14, the field with Gabriel cells and noise). The
point sources, added in the same order either way, agree to the bit. The
same comparison on a Vulkan device is tests/test_vulkan.py.
"""

import numpy as np
import pytest
import taichi as ti

from taichi_mas import config, diffusion, engine
from taichi_mas.drivers import gpu
from taichi_mas.simulation import Simulation

PAPER = "configs/paper_icma05.toml"
CASES = {
    "exact": [],
    "gabriel, noise": ["voronoi.model=gabriel", "sensors.noise_std=0.01", "sensors.noise_seed=2"],
    "robin and dirichlet sides": ["boundary.x0.C1=0.01", "boundary.y1.C2=-0.5", "boundary.x1.type=dirichlet",
                                  "boundary.x1.C=0.003", "time.T=1.0"],
}


def robot_columns(n_robots):
    return [engine.N_BASE + engine.N_PER_ROBOT * r + k for r in range(n_robots)
            for k in range(engine.N_PER_ROBOT) if k != engine.R_DOBS] + [engine.C_SAFE, engine.C_UNAVOIDABLE]


def differences(a, b, fa, fb, n_robots):
    """(sensor sum / its peak, robot columns, field / its largest value, mass / its peak)."""
    cols = robot_columns(n_robots)
    peak = np.max(np.abs(a[:, engine.C_SUM]))
    return (np.max(np.abs(a[:, engine.C_SUM] - b[:, engine.C_SUM])) / peak,
            np.max(np.abs(a[:, cols] - b[:, cols])),
            np.max(np.abs(fa - fb)) / np.max(np.abs(fa)),
            np.max(np.abs(a[:, engine.C_MASS] - b[:, engine.C_MASS])) / np.max(np.abs(a[:, engine.C_MASS])))


@pytest.mark.parametrize("case", CASES)
def test_gpu_driver_equals_the_fused_driver(case):
    sc = config.load(PAPER, CASES[case] + ["render.enabled=false"])
    fused = Simulation(sc, engine_name="fused").run()
    gpu = Simulation(sc, engine_name="gpu").run()
    assert gpu.engine == "gpu"
    d = differences(fused.series(0), gpu.series(0), fused.field(0), gpu.field(0), sc.n_robots)
    assert max(d) <= 1e-12, d


@pytest.mark.slow  # the Vulkan lane's 256^2 case compares the same two drivers (on two backends) in every run
def test_gpu_driver_on_a_grid_for_the_parallel_driver():
    # 160^2 nodes: "auto" picks the parallel driver on the CPU; the GPU
    # driver must agree with it (whose own sums are grouped differently again)
    sc = config.load(PAPER, ["grid.nx=160", "grid.ny=160", "time.T=0.4", "render.enabled=false",
                             "robots.t_react=0.1"])
    par = Simulation(sc).run()
    assert par.engine == "parallel"
    a, fa = par.series(0), par.field(0)  # before the next Simulation of this shape takes the fields over
    gpu = Simulation(sc, engine_name="gpu").run()
    b, fb = gpu.series(0), gpu.field(0)
    peak = np.max(np.abs(a[:, engine.C_SUM]))
    assert np.max(np.abs(a[:, engine.C_SUM] - b[:, engine.C_SUM])) <= 1e-12 * peak
    cols = robot_columns(sc.n_robots)
    assert np.max(np.abs(a[:, cols] - b[:, cols])) <= 1e-12
    assert np.max(np.abs(fa - fb)) <= 1e-12 * np.max(np.abs(fa))


MANY = ["robots.layout=grid", "robots.count=100", "time.T=0.3", "robots.t_react=0.05", "render.enabled=false"]


@pytest.mark.parametrize("model", ["exact", pytest.param("gabriel", marks=pytest.mark.slow)])
def test_gpu_driver_with_more_points_than_a_thread_adds(model):  # Gabriel's sentinel slots: the paper case too
    # 100 robots: the actuators' shares go through the sort by node (more
    # than engine.FAN points) and the cell keys need two radix passes
    sc = config.load(PAPER, MANY + [f"voronoi.model={model}", "voronoi.max_overlap=8"])
    fused = Simulation(sc, engine_name="fused").run()
    a, fa = fused.series(0), fused.field(0)
    gpu = Simulation(sc, engine_name="gpu").run()
    d = differences(a, gpu.series(0), fa, gpu.field(0), sc.n_robots)
    assert max(d) <= 1e-12, d


@ti.kernel
def _serial_substep(st: ti.template(), p: ti.i32, t: ti.f64):
    for b, i, j in ti.ndrange(st.B, st.nx, st.ny):
        diffusion.diffuse_node(st.rho, st.par, st.bc, b, p, i, j)
    for b in range(st.B):
        engine.add_sources(st, b, 1 - p, t)


def many_sources(n: int, sets=()):
    """The paper with n moving disturbance sources (more than a thread adds where n > 64)."""
    import tomllib

    data = tomllib.loads(open(PAPER).read())
    rng = np.random.default_rng(7)
    data["sources"] = [{"strength": 1e-3 * (1 + k % 3), "position": [float(x), float(y)],
                        "waypoints": [[0.5, 0.5]], "speed": 0.2}
                       for k, (x, y) in enumerate(rng.uniform(0.05, 0.95, (n, 2)))]
    return config.from_dict(data, ["time.T=0.3", "render.enabled=false", *sets])


def test_gpu_driver_with_more_sources_than_a_thread_adds():
    sc = many_sources(70)
    fused = Simulation(sc, engine_name="fused").run()
    a, fa = fused.series(0), fused.field(0)
    gpu_ = Simulation(sc, engine_name="gpu").run()
    assert gpu_.driver.gf.sorted_sources and gpu_.driver.gf.sorted_actuators
    d = differences(a, gpu_.series(0), fa, gpu_.field(0), sc.n_robots)
    assert max(d) <= 1e-12, d


def test_gpu_driver_with_one_sensor():
    sc = config.load(PAPER, ["sensors.nx=1", "sensors.ny=1", "voronoi.model=gabriel", "time.T=0.3",
                             "render.enabled=false"])
    fused = Simulation(sc, engine_name="fused").run()
    a, fa = fused.series(0), fused.field(0)
    gpu_ = Simulation(sc, engine_name="gpu").run()
    d = differences(a, gpu_.series(0), fa, gpu_.field(0), sc.n_robots)
    assert max(d) <= 1e-12, d


@pytest.mark.parametrize("what", ["actuators", "sources"])
def test_sorted_shares_add_as_the_serial_splat_does(what):
    # the same substep, its points added one after the other (the fused
    # driver's engine.add_sources) or sorted by node: equal to the bit
    sc = config.load(PAPER, MANY + ["robots.t_react=0.0"]) if what == "actuators" else \
        many_sources(70, ["robots.t_react=0.0"])
    sim = Simulation(sc, engine_name="gpu")
    sim.advance(20)
    st, drv = sim.st, sim.driver
    assert drv.gf.sorted_actuators and np.any(st.release.to_numpy() > 0)
    assert drv.gf.sorted_sources == (what == "sources")
    p, t = sim.parity, sim.n * sc.time.dt
    before = st.rho.to_numpy()
    _serial_substep(st, p, t)
    serial = st.rho.to_numpy()[:, 1 - p]
    st.rho.from_numpy(before)
    gpu.sort_actuators(st, drv.gf)
    gpu.substep(st, drv.gf, p, t, st.B * st.nx * st.ny)
    np.testing.assert_array_equal(st.rho.to_numpy()[:, 1 - p], serial)
    assert not np.array_equal(serial, before[:, 1 - p])


def test_the_plain_substep_runs_on_the_gpu_drivers_state():
    # benchmarks/backend_bench.py times engine.substep_parallel on a GPU-driver
    # State, which has no st.mass_row: mass = 0 must compile without it (with
    # mass a run-time flag, Taichi compiled the store and refused the kernel)
    sim = Simulation(config.load(PAPER), engine_name="gpu")
    assert not hasattr(sim.st, "mass_row")
    engine.substep_parallel(sim.st, sim.parity, 0.0, 0)
    assert np.any(sim.st.rho.to_numpy()[0, 1 - sim.parity] != 0)  # the source's first share
