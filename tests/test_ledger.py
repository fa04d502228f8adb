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

import numpy as np
import pytest

from taichi_mas import config, engine, metrics, stencil
from taichi_mas.simulation import Simulation

PAPER = "configs/paper_icma05.toml"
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
