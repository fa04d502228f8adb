"""End to end against an independent NumPy implementation (taichi_mas.reference).

The reference is written from docs/model.md with array slicing and Python loops;
no kernel code is shared with the engine except the set-up geometry.

Two scenarios. The paper's (configs/paper_icma05.toml) has zero-flux walls
only, a square grid and a field that never goes negative, so it cannot see a
wrong Robin ghost factor, a swapped axis or a missing release clamp;
tests/data/skewed.toml has all three in play (a 37 x 23 grid with Lx != Ly,
Robin sides with C1, C2 != 0, Dirichlet segments, two of them negative, an
overdosed start, five robots whose cells include ones with a negative mean
reading, and an obstacle) and runs on every driver.
"""

import importlib
from pathlib import Path
from unittest import mock

import numpy as np
import pytest

from taichi_mas import config, engine, reference
from taichi_mas.layouts import sensor_positions
from taichi_mas.reference.field import side_conditions
from taichi_mas.simulation import Simulation

SKEWED = Path(__file__).with_name("data") / "skewed.toml"
EPS = 2.0 ** -52  # f64 machine epsilon
SIDES = ("x0", "x1", "y0", "y1")


def robot_column(r, k):
    return engine.N_BASE + engine.N_PER_ROBOT * r + k


@pytest.mark.parametrize("mode", ["cvt", "uniform"])
def test_paper_run_matches_numpy_reference(mode):
    # over a whole paper run the two agree to accumulated round-off (2.6e-15
    # relative on the sum of readings, 2.2e-16 on positions, measured with
    # fast-math off): the reductions sum in different orders; 1e-12 is
    # docs/model.md §12's promise between drivers
    sc = config.load("configs/paper_icma05.toml", [f"control.mode={mode}"])
    ref = reference.run(sc)
    rows = Simulation(sc).run().series()
    np.testing.assert_allclose(rows[:, engine.C_SUM], ref["sensor_sum"], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(rows[:, engine.C_MASS], ref["mass"], rtol=1e-12, atol=1e-16)
    # counts of safe sensors are equal (compared as counts: the fraction is a division)
    np.testing.assert_array_equal(np.rint(rows[:, engine.C_SAFE] * 841), np.rint(ref["safe_fraction"] * 841))
    for r in range(sc.n_robots):
        np.testing.assert_allclose(rows[:, robot_column(r, engine.R_X)], ref["pos"][:, r, 0], atol=1e-12)
        np.testing.assert_allclose(rows[:, robot_column(r, engine.R_Y)], ref["pos"][:, r, 1], atol=1e-12)
        np.testing.assert_allclose(rows[:, robot_column(r, engine.R_U)], ref["release"][:, r], rtol=1e-12, atol=1e-16)


# --- the skewed scenario -----------------------------------------------------------------

def run_reference(sc):
    """(reference.run(sc), scale): scale["F"] is the largest |rho| of any
    substep and scale["A"] the largest sum of |readings| of any row, recorded
    from the reference's own steps (the scales of the bounds below)."""
    mod = importlib.import_module("taichi_mas.reference.run")  # the module (reference.run is the function)
    scale = {"F": float(np.abs(reference.initial_field(sc)).max()), "A": 0.0}
    step, read = mod.step_field, mod.read_bilinear

    def step_field(*a, **k):
        rho = step(*a, **k)
        scale["F"] = max(scale["F"], float(np.abs(rho).max()))
        return rho

    def read_bilinear(*a):
        r = read(*a)
        scale["A"] = max(scale["A"], float(np.abs(r).sum()))
        return r

    with mock.patch.object(mod, "step_field", step_field), mock.patch.object(mod, "read_bilinear", read_bilinear):
        ref = mod.run(sc)
    return ref, scale


def bounds(sc, scale):
    """How far the kernels may be from the reference, f64, quantity by quantity.

    Both compute the same arithmetic in another order, so they differ by
    round-off only, and it is bounded as in docs/model.md §12-13:
    - field: every substep is a convex combination of a node and its
      neighbours (lambda = k dt_s (1/hx^2 + 1/hy^2) <= 1/2, and a Robin side's
      2h C2 term, C2 <= 0, only shrinks the centre weight; both checked
      below), so it does not amplify a difference, and adds at most a few
      roundings of values <= F: |d rho| <= 4 N eps F after N substeps.
    - a reading is a convex combination of 4 nodes: (4N + 4) eps F; the sum
      of S readings, added in another order, S eps A more.
    - mass, hx hy sum w rho over nx ny nodes, sum w hx hy = Lx Ly:
      Lx Ly (4N + nx ny) eps F.
    - release, K_c times a cell's mean reading (the sum over at most S
      sensors in another order, then / count): K_c (4N + 4 + S) eps F.
    - robot paths: no bound a priori (a centroid divides by its cell's
      density mass, as small as 3.7e-6 here at the first update, and the
      obstacle's force grows as 1/g^2), so they are held to docs/model.md
      §12's promise between drivers, 1e-12 in domain units.
    Here (N = 400, S = 187, F = 0.29, A = 2.4) the bounds are 1.0e-13 (field),
    1.9e-11 (sum), 1.5e-13 (mass), 2.3e-14 (release); measured on the three
    drivers: at most 4.4e-16, 1.3e-15, 3.5e-18, 2.6e-18 and paths 2.2e-16, a
    margin of 10^2 to 10^4, while a wrong ghost factor, a swapped centroid or
    a missing clamp moves these numbers by 1e-5 of their size or more.
    """
    n_sub = sc.n_steps * sc.substeps
    n_s = _n_sensors(sc)
    lam = sc.diffusion.k * sc.time.dt / sc.substeps * (1 / sc.hx ** 2 + 1 / sc.hy ** 2)
    assert lam <= 0.5 and all((side_conditions(sc, s)["C2"] <= 0).all() for s in SIDES)  # the convexity above
    F, A = scale["F"], scale["A"]
    return {"field": 4 * n_sub * EPS * F,
            "sum": n_s * (4 * n_sub + 4) * EPS * F + n_s * EPS * A,
            "mass": sc.grid.Lx * sc.grid.Ly * (4 * n_sub + sc.grid.nx * sc.grid.ny) * EPS * F,
            "release": sc.control.K_c * (4 * n_sub + 4 + n_s) * EPS * F,
            "path": 1e-12}


def _n_sensors(sc):
    return len(sensor_positions(sc))


def assert_matches_reference(sc, rows, field, ref, scale):
    """The rows and final field of a kernel run against the reference's, within :func:`bounds`."""
    b = bounds(sc, scale)
    assert rows.shape[0] == len(ref["t"])
    for name, got, want in (("field", field, ref["field"]), ("sum", rows[:, engine.C_SUM], ref["sensor_sum"]),
                            ("mass", rows[:, engine.C_MASS], ref["mass"])):
        d = np.max(np.abs(got - want))
        assert d <= b[name], (name, d, b[name])
    n_s = _n_sensors(sc)
    np.testing.assert_array_equal(np.rint(rows[:, engine.C_SAFE] * n_s), np.rint(ref["safe_fraction"] * n_s))
    for r in range(sc.n_robots):
        for k, ax in ((engine.R_X, 0), (engine.R_Y, 1)):
            d = np.max(np.abs(rows[:, robot_column(r, k)] - ref["pos"][:, r, ax]))
            assert d <= b["path"], ("path", r, ax, d)
        d = np.max(np.abs(rows[:, robot_column(r, engine.R_U)] - ref["release"][:, r]))
        assert d <= b["release"], ("release", r, d, b["release"])


@pytest.fixture(scope="module")
def skewed():
    sc = config.load(SKEWED)
    ref, scale = run_reference(sc)
    return sc, ref, scale


def test_the_skewed_scenario_exercises_what_it_is_for(skewed):
    # each thing the scenario is for, seen in the reference run itself
    sc, ref, _ = skewed
    assert sc.grid.nx != sc.grid.ny and sc.grid.Lx != sc.grid.Ly and sc.hx != sc.hy
    cond = {s: side_conditions(sc, s) for s in SIDES}
    robin = [s for s in SIDES if ((~cond[s]["dirichlet"]) & (cond[s]["C1"] != 0) & (cond[s]["C2"] != 0)).any()]
    assert len(robin) >= 2
    assert any((cond[s]["dirichlet"] & (cond[s]["C"] < 0)).any() for s in SIDES)
    active = ref["t"] >= sc.robots.t_react
    # robots that stay at rate 0 although their cell has sensors (mean reading < 0: the clamp acts) ...
    assert (ref["release"][active] == 0).all(axis=0).sum() >= 2
    # ... and robots that release: the release law is exercised too
    assert (ref["release"][active] > 0).any(axis=0).sum() >= 2
    # robots travel toward centroids whose x and y differ (a swapped centroid sends them elsewhere)
    end = ref["pos"][-1]
    moving = np.linalg.norm(end - ref["pos"][0], axis=1) > 1e-2
    assert (moving & (np.abs(end[:, 0] - end[:, 1]) > 0.1)).sum() >= 3


DRIVERS = {
    "fused": ("fused", []),
    "parallel": ("parallel", []),
    "gpu": ("gpu", []),
    # the built-in law written against the controller interface (taichi_mas/laws.py,
    # docs/model.md §14): its own centroid and clamp, checked against the same reference
    "gpu, laws.CVT": ("gpu", ["control.controller=taichi_mas.laws:CVT"]),
}


@pytest.mark.parametrize("case", DRIVERS)
def test_the_skewed_scenario_matches_numpy_reference(skewed, case):
    sc, ref, scale = skewed
    driver, keys = DRIVERS[case]
    if keys:
        sc = config.load(SKEWED, keys)
    sim = Simulation(sc, driver).run()
    assert sim.engine == driver
    assert_matches_reference(sc, sim.series(0), sim.field(0), ref, scale)
