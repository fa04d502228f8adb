"""The field solver against conservation laws, analytic solutions and its twin."""

import math

import numpy as np
import pytest

from taichi_mas import config
from taichi_mas.simulation import Simulation
from taichi_mas.reference import step_field, trapezoid_mass

# One shape for most tests (31 x 31, no robots, no sensors, 2 sources) so that
# the kernels compile once; unused sources have strength 0.
FIELD = {"sensors": {"layout": "none"}, "time": {"T": 1.0, "dt": 0.002}}


def scenario(**tables):
    d = {k: dict(v) if isinstance(v, dict) else v for k, v in FIELD.items()}
    for k, v in tables.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            d[k] = {**d[k], **v}
        else:
            d[k] = v
    d.setdefault("sources", [{"strength": 0.0, "position": [0.5, 0.5]}, {"strength": 0.0, "position": [0.5, 0.5]}])
    return config.from_dict(d)


def mass_series(sim):
    return sim.series()[:, 1]


def test_zero_flux_conserves_mass_f64():
    # docs/model.md §3: with zero-flux walls and no sources the trapezoid mass is an
    # exact invariant of the scheme; only round-off remains (f64: 1e-12).
    sc = scenario(initial={"type": "gaussian", "amplitude": 1.0, "center": [0.3, 0.6], "sigma": 0.1})
    sim = Simulation(sc).run()
    m = mass_series(sim)
    assert abs(m[-1] - m[0]) / m[0] < 1e-12
    assert np.max(np.abs(m - m[0])) / m[0] < 1e-12


def test_zero_flux_conserves_mass_f32(f32):
    # f32 field, f64 sums: each substep rounds every (positive) node value by
    # at most half an f32 ulp, so the mass moves by at most 2^-24 * M per
    # step; over n steps the bound is n * 2^-24 relative (worst case, all
    # roundings one way).
    sc = scenario(initial={"type": "gaussian", "amplitude": 1.0, "center": [0.3, 0.6], "sigma": 0.1})
    sim = Simulation(sc).run()
    m = mass_series(sim)
    n = sc.n_steps
    assert np.max(np.abs(m - m[0])) / m[0] <= n * 2.0 ** -24


@pytest.mark.parametrize("side,length", [("x1", 1.0), ("y0", 1.0)])
def test_robin_flux_changes_mass_at_k_C1_L(side, length):
    # d rho/dn = C1 on one side: d M/dt = k * C1 * L (the outward flux
    # integral); the ghost-node scheme adds exactly dt_s k C1 L per substep.
    C1 = 0.7
    sc = scenario(boundary={side: {"type": "robin", "C1": C1}})
    sim = Simulation(sc).run()
    m = mass_series(sim)
    t = sim.series()[:, 0]
    expected = sc.diffusion.k * C1 * length * t
    assert np.max(np.abs(m - expected)) <= 1e-12 * expected[-1]


def test_paper_source_mass_matches_integral():
    # docs/model.md §4: A(t) = (20/900) e^-t, so M(t) = (20/900)(1 - e^-t). The scheme
    # adds A(t_m) dt_s each substep: a left Riemann sum, which for a
    # decreasing A overshoots the integral by between 0 and dt * (A(0) - A(t)).
    A0 = 20 / 900
    sc = scenario(sources=[{"strength": A0, "profile": "exp", "decay": 1.0, "position": [0.75, 0.35]},
                           {"strength": 0.0, "position": [0.5, 0.5]}])
    sim = Simulation(sc).run()
    t = sim.series()[:, 0]
    m = mass_series(sim)
    exact = A0 * (1 - np.exp(-t))
    dt = sc.time.dt
    bound = dt * A0 * (1 - np.exp(-t))
    assert np.all(m - exact >= -1e-16)
    assert np.all(m - exact <= bound + 1e-16)
    # and it is the left Riemann sum to round-off
    riemann = np.concatenate([[0.0], np.cumsum(A0 * np.exp(-t[:-1]) * dt)])
    assert np.max(np.abs(m - riemann)) < 1e-14


def test_source_window_and_moving_source():
    # an on/off window: mass only grows during [t_on, t_off), by A*(t_off - t_on)
    sc = scenario(sources=[{"strength": 0.01, "t_on": 0.2, "t_off": 0.6, "position": [0.2, 0.2],
                            "waypoints": [[0.8, 0.8]], "speed": 1.0},
                           {"strength": 0.0, "position": [0.5, 0.5]}])
    sim = Simulation(sc).run()
    m = mass_series(sim)
    assert abs(m[-1] - 0.01 * 0.4) < 1e-14
    assert m[int(0.2 / 0.002)] == 0.0
    # the moving source has smeared its mass along the diagonal
    f = sim.field()
    i = np.arange(31)
    diag = f[i, i]
    assert diag[9] > 0 and diag[21] > 0  # (0.3, 0.3) and (0.7, 0.7)


def _gaussian_error(n):
    # Heat kernel of a Gaussian: sigma^2(t) = sigma0^2 + 2 k t, amplitude
    # sigma0^2 / sigma^2(t). The zero-flux walls reflect it: the exact
    # solution on [0, 1]^2 is the sum over the mirror images 2m +- x0 in x
    # and 2m +- y0 in y (method of images); |m| <= 2 leaves < e^-100.
    k, s0, A = 0.01, 0.05, 1.0
    h = 1.0 / (n - 1)
    dt = 0.1 * h * h / k  # k dt (2/h^2) = 0.2 at every resolution: error O(h^2)
    n_steps = 64 * ((n - 1) // 32) ** 2
    T = n_steps * dt
    c = (0.5, 0.4)
    sc = config.from_dict({"grid": {"nx": n, "ny": n}, "time": {"T": T, "dt": dt}, "diffusion": {"k": k},
                           "sensors": {"layout": "none"}, "control": {"period": dt},
                           "initial": {"type": "gaussian", "amplitude": A, "center": list(c), "sigma": s0}})
    sim = Simulation(sc).run()
    x = np.arange(n) * h
    s2 = s0 ** 2 + 2 * k * T

    def images(u, u0):
        return sum(np.exp(-(u - (2 * m + sgn * u0)) ** 2 / (2 * s2)) for m in range(-2, 3) for sgn in (1, -1))

    exact = A * s0 ** 2 / s2 * np.outer(images(x, c[0]), images(x, c[1]))
    err = sim.field() - exact
    return h, math.sqrt(trapezoid_mass(err ** 2, h, h))


def test_gaussian_heat_kernel_second_order():
    hs, errs = zip(*[_gaussian_error(n) for n in (33, 65, 129)])
    order = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    print("heat kernel L2 errors", errs, "order", order)
    assert 1.9 <= order <= 2.1, (order, errs)
    assert errs[-1] < 1e-4  # L2 error at h = 1/128, measured 5.8e-6 (README, Accuracy)


@pytest.mark.parametrize("case", ["constant", "dirichlet-dirichlet", "dirichlet-robin", "dirichlet-robin-C2"])
def test_linear_steady_states_exact(case, tmp_path):
    # Each profile is a discrete steady state: the 5-point Laplacian of a
    # linear function is 0, and the Robin ghost node of a linear profile
    # reproduces its slope, so one step changes it only by round-off.
    a, b, C1, C2 = 0.3, 1.1, 0.5, 0.2
    x = np.arange(31)[:, None] / 30 * np.ones((1, 31))
    bnd = {}
    if case == "constant":
        prof = np.full((31, 31), a)
        bnd = {s: {"type": "dirichlet", "C": a} for s in ("x0", "x1", "y0", "y1")}
    elif case == "dirichlet-dirichlet":
        prof = a + (b - a) * x
        bnd = {"x0": {"type": "dirichlet", "C": a}, "x1": {"type": "dirichlet", "C": b}}
    elif case == "dirichlet-robin":
        prof = a + C1 * x
        bnd = {"x0": {"type": "dirichlet", "C": a}, "x1": {"type": "robin", "C1": C1}}
    else:
        s = (C1 + C2 * a) / (1 - C2)  # d rho/dx at x = 1 equals C1 + C2 rho(1)
        prof = a + s * x
        bnd = {"x0": {"type": "dirichlet", "C": a}, "x1": {"type": "robin", "C1": C1, "C2": C2}}
    path = tmp_path / "ic.npy"
    np.save(path, prof)
    sc = scenario(boundary=bnd, initial={"type": "file", "path": str(path)})
    sim = Simulation(sc).run()
    assert np.max(np.abs(sim.field() - prof)) < 1e-13


@pytest.mark.parametrize("precision", ["f64", "f32"])
def test_stencil_matches_numpy_twin(precision, request):
    # random field, a different boundary kind on every side, two sources
    if precision == "f32":
        request.getfixturevalue("f32")
    rng = np.random.default_rng(3)
    ic = rng.uniform(-1, 1, (31, 31))
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        np.save(f"{d}/ic.npy", ic)
        bnd = {"x0": {"type": "dirichlet", "C": 0.25}, "x1": {"type": "robin", "C1": 0.3, "C2": -0.4},
               "y0": {"type": "robin", "C1": -0.2, "C2": 0.1}, "y1": {"type": "dirichlet", "C": -0.5}}
        srcs = [{"strength": 0.01, "position": [0.41, 0.52]},
                {"strength": 0.02, "profile": "exp", "decay": 2.0, "position": [0.999, 0.5]}]
        sc = scenario(boundary=bnd, initial={"type": "file", "path": f"{d}/ic.npy"}, sources=srcs)
        sim = Simulation(sc)
        n = 20
        sim.advance(n)
        from taichi_mas.reference import initial_field

        ref = initial_field(sc)
    tol = 1e-13 if precision == "f64" else 1e-5
    assert np.max(np.abs(sim.field() - twin(ref, sc, n))) < tol


def twin(ref, sc, n):
    """n control steps of the NumPy twin (one substep each) from ref, with
    the scenario's fixed sources."""
    def at(t):
        return [(s.position[0], s.position[1], s.strength * (math.exp(-s.decay * t) if s.profile == "exp" else 1))
                for s in sc.sources]

    for m in range(n):
        ref = step_field(ref, sc, at, m * sc.time.dt)
    return ref


def test_identical_runs_bitwise_identical():
    sc = scenario(initial={"type": "gaussian"}, sources=[{"strength": 0.01, "position": [0.3, 0.3]},
                                                          {"strength": 0.0, "position": [0.5, 0.5]}])
    a = Simulation(sc).run().series()
    b = Simulation(sc).run().series()
    assert np.array_equal(a, b)


def test_fused_and_parallel_drivers_agree():
    sc = scenario(initial={"type": "gaussian"}, boundary={"x0": {"type": "dirichlet", "C": 0.1}},
                  sources=[{"strength": 0.01, "position": [0.3, 0.3]}, {"strength": 0.0, "position": [0.5, 0.5]}])
    a = Simulation(sc, engine_name="fused").run()
    b = Simulation(sc, engine_name="parallel").run()
    assert np.max(np.abs(a.field() - b.field())) < 1e-15
    assert np.max(np.abs(a.series() - b.series())) < 1e-14


def test_f32_field_sums_in_f64(f32):
    # A constant f32 field c32 = fl32(1/3): the trapezoid mass must be
    # c32 * Lx * Ly to f64 round-off (961 terms: ~1e-13), which an f32
    # accumulator (error ~1e-7 relative) cannot reach.
    sc = scenario(initial={"type": "gaussian", "amplitude": 1 / 3, "sigma": 1e9})
    sim = Simulation(sc)
    sim.advance(1)
    c32 = float(np.float32(1 / 3))
    m = sim.series()[0, 1]
    assert abs(m - c32) / c32 < 1e-13
