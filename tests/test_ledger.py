"""The mass ledger (docs/model.md §13): every change of the field's mass is
a source, a release or a boundary term, to round-off.

residual(n) = mass(n) - mass(0) - source_in(n) + released(n) + boundary_out(n).

Bound: one substep rounds each node's update and each splat share once or
twice, so it moves the mass by at most about 4 eps times the mass of |rho|,
which never exceeds what has entered the books in absolute value (the scale
below: |mass| at its largest plus the three terms' magnitudes). After N
substeps: |residual| <= 4 N eps scale. Measured: 6e-16 to 1.5e-15 of the
scale in f64, 4e-8 to 9e-8 in f32, over 1,000 substeps (T = 2 s; a few
eps: the roundings mostly cancel), so the bound has a margin of about
10^3. The tests run T = 1 s (500 substeps) to keep the suite short.
"""

from pathlib import Path

import numpy as np
import pytest

from taichi_mas import config, engine, metrics, stencil
from taichi_mas.reference.field import dirichlet_nodes, side_conditions, trapezoid_weights
from taichi_mas.simulation import Simulation

PAPER = "configs/paper_icma05.toml"
SKEWED = Path(__file__).with_name("data") / "skewed.toml"
EPS = {"f64": 2.0 ** -52, "f32": 2.0 ** -23}
T = ["time.T=1.0", "render.enabled=false"]
CASES = {
    "paper, cvt": [],
    "paper, uniform": ["control.mode=uniform"],
    "paper, uncontrolled": ["control.mode=uncontrolled"],
    "robin walls": ["boundary.x0.C1=0.01", "boundary.y1.C2=-0.5", "boundary.x1.C1=-0.004", "boundary.x1.C2=-0.3"],
    "dirichlet sides": ["boundary.x1.type=dirichlet", "boundary.x1.C=0.003", "boundary.y0.type=dirichlet",
                        "boundary.y0.C=0.0"],
    "segments": ["boundary.x1.segments=[{range = [0.2, 0.5], type = 'dirichlet', C = 0.0}]",
                 "boundary.y1.segments=[{range = [0.1, 0.6], type = 'robin', C1 = 0.01, C2 = -0.5}]"],
    "moving source": ["sources.0.waypoints=[[0.05, 0.1], [0.9, 0.1]]", "sources.0.speed=0.6",
                      "boundary.y0.type=dirichlet", "boundary.y0.C=0.0"],
}


def scale(rows):
    return (np.max(np.abs(rows[:, engine.C_MASS])) + np.max(np.abs(rows[:, engine.C_SOURCE_IN]))
            + np.max(np.abs(rows[:, engine.C_RELEASED])) + np.max(np.abs(rows[:, engine.C_BOUNDARY_OUT])))


def check(rows, sc, precision):
    n_sub = (len(rows) - 1) * sc.substeps
    res = metrics.residuals(rows)
    assert np.all(np.isfinite(res))
    bound = 4 * n_sub * EPS[precision] * scale(rows)
    assert np.max(np.abs(res)) <= bound, (np.max(np.abs(res)), bound)
    # the robots' own columns add up to the total released
    n_r = sc.n_robots
    per = rows[:, [engine.N_BASE + engine.N_PER_ROBOT * r + engine.R_RELEASED for r in range(n_r)]]
    assert np.max(np.abs(per.sum(axis=1) - rows[:, engine.C_RELEASED])) <= 1e-12 * max(scale(rows), 1e-300)
    return res


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("driver", ["fused", "parallel", "gpu"])
def test_the_ledger_closes_f64(case, driver):
    sc = config.load(PAPER, CASES[case] + T)
    rows = Simulation(sc, engine_name=driver).run().series(0)
    check(rows, sc, "f64")
    if case == "paper, uncontrolled":
        assert np.all(rows[:, engine.C_RELEASED] == 0.0)
    if case.startswith("paper"):
        assert np.all(rows[:, engine.C_BOUNDARY_OUT] == 0.0)  # zero-flux walls: not a grain leaves
    else:
        assert np.max(np.abs(rows[:, engine.C_BOUNDARY_OUT])) > 1e-5 * scale(rows)  # the walls take part


# each f32 case compiles every kernel anew (a new runtime); "segments" has a Dirichlet and a Robin
# part, so the whole-side cases run by default in f64 only
@pytest.mark.parametrize("case", ["paper, cvt", pytest.param("robin walls", marks=pytest.mark.slow),
                                  pytest.param("dirichlet sides", marks=pytest.mark.slow), "segments"])
def test_the_ledger_closes_f32(case, f32):
    sc = config.load(PAPER, CASES[case] + T)
    for driver in ("fused", "parallel", "gpu"):
        check(Simulation(sc, engine_name=driver).run().series(0), sc, "f32")


def test_dropping_a_boundary_term_breaks_the_books():
    # the test above can fail: without boundary_out the Robin and Dirichlet
    # cases are off by far more than the bound
    for case in ("robin walls", "dirichlet sides"):
        sc = config.load(PAPER, CASES[case] + T)
        rows = Simulation(sc).run().series(0).copy()
        rows[:, engine.C_BOUNDARY_OUT] = 0.0
        with pytest.raises(AssertionError):
            check(rows, sc, "f64")


def boundary_inflow(sc, rho):
    """(inflow, sum of |terms|, number of terms): the mass one substep brings
    into the field through the boundary, from rho before it, written out here
    from docs/model.md §1 and §3 (not from the package's robin_ghost or
    node_inflow, which the books above are made of and would share a bug of).

    Robin, §3: d rho/dn = C1 + C2 rho_b, n outward, by the centred difference
    (rho_ghost - rho_inner) / (2h) at the boundary node b, so
        rho_ghost = rho_inner + 2h (C1 + C2 rho_b),
    h = hx on the x sides, hy on the y sides. The stencil's term in that
    direction at b is then k dt_s (rho_inner - 2 rho_b + rho_ghost) / h^2
    = k dt_s [2 (rho_inner - rho_b) / h^2 + 2h (C1 + C2 rho_b) / h^2]. In the
    trapezoid mass (§1: b has half the weight of the inner node in that
    direction) the first part cancels the inner node's exchange with b;
    what is left is w_b hx hy k dt_s 2h (C1 + C2 rho_b) / h^2, per direction
    in which b lies on a Robin side (both at a corner of two Robin sides).
    Dirichlet, §3: the node never changes, so a free neighbour's exchange
    with it, w hx hy k dt_s (C - rho) / h^2, has no partner. Inside, every
    exchange cancels pairwise."""
    nx, ny = rho.shape
    hx, hy = sc.hx, sc.hy
    kd = sc.diffusion.k * sc.time.dt / sc.substeps
    area = trapezoid_weights(nx, ny) * hx * hy
    fixed, value = dirichlet_nodes(sc)  # the NumPy twin's tables, written from §3 too
    terms = []
    for side, at, h in (("x0", np.s_[0, :], hx), ("x1", np.s_[-1, :], hx), ("y0", np.s_[:, 0], hy),
                        ("y1", np.s_[:, -1], hy)):
        c = side_conditions(sc, side)
        ghost_minus_inner = 2 * h * (c["C1"] + c["C2"] * rho[at])
        terms.append((area[at] * kd * ghost_minus_inner / h ** 2)[~fixed[at]])
    for node, nb, h in ((np.s_[1:, :], np.s_[:-1, :], hx), (np.s_[:-1, :], np.s_[1:, :], hx),
                        (np.s_[:, 1:], np.s_[:, :-1], hy), (np.s_[:, :-1], np.s_[:, 1:], hy)):
        terms.append((area[node] * kd * (value[nb] - rho[node]) / h ** 2)[~fixed[node] & fixed[nb]])
    t = np.concatenate(terms)
    return float(t.sum()), float(np.abs(t).sum()), len(t)


def touches_a_dirichlet_node(sc, x, y):
    """Whether a point's bilinear splat (§4) has a share on a Dirichlet node (which drops it)."""
    fixed, _ = dirichlet_nodes(sc)
    i0 = min(max(int(np.floor(x / sc.hx)), 0), sc.grid.nx - 2)
    j0 = min(max(int(np.floor(y / sc.hy)), 0), sc.grid.ny - 2)
    return bool(fixed[i0:i0 + 2, j0:j0 + 2].any())


# the other drivers' books are tied to the fused driver's by test_the_ledger_closes_f64 and
# tests/test_reference.py (each driver's mass against the NumPy reference); each costs a compile
# of its own (one substep a step is a shape of its own), so they run with the slow tests
@pytest.mark.parametrize("driver", ["fused", pytest.param("parallel", marks=pytest.mark.slow),
                                    pytest.param("gpu", marks=pytest.mark.slow)])
def test_the_boundary_term_is_the_ghost_nodes_surplus(driver):
    # tests/data/skewed.toml: Robin sides with C1, C2 != 0 on a 37 x 23 grid
    # with hx != hy, Dirichlet segments, one reaching a corner. One substep a
    # step, so the field before each substep is the field of a row. Step n's
    # boundary_out must be minus boundary_inflow of the field at t_n: a ghost
    # factor off in the package (robin_ghost, shared by the stencil and the
    # books) closes the books of check() but not this.
    # Bound: both sides add the same n products, each a few roundings (8 eps)
    # off, in other orders (n eps of the sum of |terms|); the cumulative
    # column and its difference add 2 eps of its size:
    # |d| <= (n + 8) eps sum|terms| + 2 eps max|boundary_out|.
    sc = config.load(SKEWED, ["time.substeps=1"])
    sim = Simulation(sc, driver)
    expected = []
    for n in range(sc.n_steps):
        expected.append(boundary_inflow(sc, sim.field(0)))
        sim.advance(1, observe_last=n == sc.n_steps - 1)
    rows = sim.series(0)
    check(rows, sc, "f64")  # and the books close: the mass moved by what they say
    # no source or actuator share falls on a Dirichlet node (those shares are booked as leaving, §13,
    # and boundary_inflow does not count them)
    assert not any(touches_a_dirichlet_node(sc, *s.position) for s in sc.sources) and not sc.sources[0].waypoints
    for r in range(sc.n_robots):
        xy = rows[:, [engine.N_BASE + engine.N_PER_ROBOT * r + k for k in (engine.R_X, engine.R_Y)]]
        assert not any(touches_a_dirichlet_node(sc, x, y) for x, y in xy)
    got = -np.diff(rows[:, engine.C_BOUNDARY_OUT])
    want, size, n_terms = np.array(expected).T
    bound = (n_terms + 8) * EPS["f64"] * size + 2 * EPS["f64"] * np.max(np.abs(rows[:, engine.C_BOUNDARY_OUT]))
    assert np.all(np.abs(got - want) <= bound), np.max(np.abs(got - want) / bound)
    assert np.min(np.abs(want)) > 1e3 * np.max(bound)  # every step's boundary term is far above the bound


def test_a_source_on_a_dirichlet_side_counts_what_the_side_drops():
    # a source on the wall: its shares on the Dirichlet nodes never reach the
    # field, so they are booked as leaving through the boundary at once
    sc = config.load(PAPER, ["sources.0.position=[0.75, 0.0]", "boundary.y0.type=dirichlet", "boundary.y0.C=0.0",
                             "control.mode=uncontrolled", "time.T=0.1", "render.enabled=false"])
    rows = Simulation(sc).run().series(0)
    check(rows, sc, "f64")
    assert rows[1, engine.C_BOUNDARY_OUT] == pytest.approx(rows[1, engine.C_SOURCE_IN], rel=1e-12)


def test_overdose_fraction_counts_the_sensors_below_the_band():
    sc = config.load(PAPER, ["control.K_c=0.5", "time.T=1.5", "render.enabled=false"])  # strong: overdoses
    sim = Simulation(sc)
    sim.advance(sc.n_steps, observe_last=True)
    rows = sim.series(0)
    reading = sim.st.reading.to_numpy()[0, :sim.shape.n_sensors]
    assert rows[-1, engine.C_OVERDOSE] == np.count_nonzero(reading < sc.sensors.safe_min) / len(reading)
    assert rows[-1, engine.C_OVERDOSE] > 0
    for driver in ("parallel", "gpu"):
        other = Simulation(sc, engine_name=driver).run().series(0)
        np.testing.assert_array_equal(other[:, engine.C_OVERDOSE], rows[:, engine.C_OVERDOSE])


@pytest.mark.parametrize("name", ["fast", "fused16"])
def test_the_ledger_closes_through_the_blocked_stencil(tmp_path, monkeypatch, name):
    # test_stencil's batch: Dirichlet and Robin (C1, C2 != 0) sides mixed,
    # sources on the boundary, moving and switched, three actuators, 17
    # substeps a step; the temporally blocked pass counts each row's inflow
    # once, in its own strip
    import test_stencil as ts

    scs = ts.batch(tmp_path)
    monkeypatch.setattr(stencil, "advance_field", ts.VARIANTS[name])
    sim = Simulation(scs, engine_name="parallel")
    sim.advance(6, observe_last=True)
    for b in range(2):
        rows = sim.series(b)
        check(rows, scs[b], "f64")
        assert np.max(np.abs(rows[:, engine.C_BOUNDARY_OUT])) > 1e-3


def test_summary_and_one_line_report_the_ledger(tmp_path):
    from taichi_mas.runner import one_screen, run_scenario

    sc = config.load(PAPER, CASES["robin walls"] + ["time.T=0.5", "render.enabled=false"])
    res = run_scenario(sc, tmp_path / "o", quiet=True, render=False)
    led = res.summary["ledger"]
    assert set(led) == {"mass_initial", "mass_final", "source_in", "released", "boundary_out", "max_residual"}
    gap = led["mass_final"] - (led["mass_initial"] + led["source_in"] - led["released"] - led["boundary_out"])
    assert abs(gap) <= led["max_residual"] + 1e-18
    text = one_screen(res.summary, res.run_info)
    line = [x for x in text.splitlines() if x.startswith("ledger")]
    assert len(line) == 1 and "boundary" in line[0] and "residual" in line[0]
    header = (tmp_path / "o" / "series.csv").read_text().splitlines()[0].split(",")
    assert {"source_in", "released", "boundary_out", "overdose_fraction", "released_1"} <= set(header)


@pytest.mark.parametrize("safe,want", [
    ([1.0, 0.99, 0.995, 0.991], 0.0),  # never below 90 %: nothing to recover from (its lowest point, t = 0.1, was 0.1 before)
    ([1.0, 0.5, 0.7, 0.95, 0.8], 0.3),  # back to 90 % at t = 0.3 after the lowest point at t = 0.1
    ([1.0, 0.8, 0.6, 0.7], None),  # never back
])
def test_t_safe_90_is_the_time_back_to_90_percent_safe(safe, want):
    sc = config.load("configs/paper_icma05.toml", ["render.enabled=false"])
    rows = np.zeros((len(safe), engine.N_BASE + engine.N_PER_ROBOT * sc.n_robots))
    rows[:, engine.C_T] = 0.1 * np.arange(len(safe))
    rows[:, engine.C_SUM] = 1.0
    rows[:, engine.C_SAFE] = safe
    got = metrics.summarize(rows, sc)["t_safe_90"]
    assert got == (None if want is None else pytest.approx(want))
