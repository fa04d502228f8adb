"""Boundary conditions by segment (docs/model.md §3, taichi_mas.boundary).

A segment is rows of the per-node boundary table that the stepping reads,
so the tests check: which nodes a segment holds (and the refusals), that a
segment over a whole side is that side to the bit, the stepping against its
NumPy twin with segments of every kind and at the corners, the ledger
through a segment, and second-order convergence to an analytic solution
whose boundary is given by segments.
"""

import math

import numpy as np
import pytest

from taichi_mas import boundary, config, engine, metrics
from taichi_mas.reference import initial_field, trapezoid_mass
from taichi_mas.simulation import Simulation

from test_field import scenario, twin  # the 31 x 31 shape test_field compiles
from test_ledger import check as check_ledger

PAPER = "configs/paper_icma05.toml"


def seg(lo, hi, type_, **consts):
    return {"range": [lo, hi], "type": type_, **consts}


# --- which nodes a segment holds ---------------------------------------------------

def test_a_segment_holds_the_nodes_of_its_closed_range():
    sc = scenario(boundary={"x1": {"segments": [seg(0.3, 0.5, "dirichlet", C=0.2)]}})  # h = 1/30
    assert boundary.segment_nodes(sc, "x1", sc.boundary.x1.segments[0]) == (9, 15)  # 0.3 = 9 h, 0.5 = 15 h
    rows = boundary.conditions(sc, "x1")
    assert [n for n, r in enumerate(rows) if r[0]] == list(range(9, 16))
    assert rows[9] == (True, 0.2, 0.0, 0.0) and rows[8] == (False, 0.0, 0.0, 0.0)
    # one node: a range between nodes that reaches one; and the corners
    one = scenario(boundary={"y0": {"segments": [seg(0.49, 0.51, "dirichlet"), seg(0.0, 0.0, "robin", C1=1.0)]}})
    assert boundary.segment_nodes(one, "y0", one.boundary.y0.segments[0]) == (15, 15)
    assert boundary.conditions(one, "y0")[0] == (False, 0.0, 1.0, 0.0)
    assert not boundary.closed(one) and boundary.closed(scenario())


@pytest.mark.parametrize("segments,words", [
    ([{"range": [0.3, 0.5], "C": 0.0}], "segments.0 needs a type"),
    ([seg(0.3, 0.5, "dirichlt")], "did you mean 'dirichlet'"),
    ([seg(0.5, 0.3, "dirichlet")], "0 <= from <= to <= 1"),
    ([seg(0.3, 1.2, "robin")], "0 <= from <= to <= 1"),
    ([{"range": [0.3], "type": "robin"}], "must be two finite numbers"),
    ([seg(0.31, 0.32, "robin")], "holds no node"),
    ([seg(0.3, 0.5, "robin"), seg(0.5, 0.7, "dirichlet")], "both hold the node at y = 0.5"),
    ([seg(0.1, 0.2, "robin", C1=math.inf)], "segments.0.C1 = inf must be a finite number"),
])
def test_bad_segments_are_refused_naming_the_key(segments, words):
    with pytest.raises(config.ConfigError, match=words) as e:
        config.load(PAPER, [f"boundary.x1.segments={_toml(segments)}"])
    assert "boundary.x1.segments" in str(e.value) and "\n" not in str(e.value)


def _toml(segments):
    def val(v):
        return f"[{', '.join(map(val, v))}]" if isinstance(v, list) else (repr(v) if isinstance(v, str) else str(v))
    return "[" + ", ".join("{" + ", ".join(f"{k} = {val(v)}" for k, v in s.items()) + "}" for s in segments) + "]"


def test_a_segment_constant_can_be_set_from_the_command_line():
    sc = config.load("configs/absorbing_window.toml", ["boundary.x1.segments.0.C=0.25"])
    assert sc.boundary.x1.segments[0].C == 0.25
    with pytest.raises(config.ConfigError, match="--set boundary.x1.segments.0.range"):
        config.load("configs/absorbing_window.toml", ["boundary.x1.segments.0.range=[0.9, 0.1]"])


# --- a segment over a whole side is the side ---------------------------------------

WHOLE = {
    "dirichlet x1": (["boundary.x1.type=dirichlet", "boundary.x1.C=0.003"],
                     ["boundary.x1.segments=[{range = [0.0, 1.0], type = 'dirichlet', C = 0.003}]"]),
    "robin y0": (["boundary.y0.C1=0.01", "boundary.y0.C2=-0.5"],
                 ["boundary.y0.segments=[{range = [0.0, 1.0], type = 'robin', C1 = 0.01, C2 = -0.5}]"]),
}


@pytest.mark.parametrize("case", WHOLE)
@pytest.mark.parametrize("driver", ["fused", "parallel", "gpu"])
def test_a_segment_over_a_whole_side_equals_the_side_bit_for_bit(case, driver):
    side, segment = WHOLE[case]
    runs = []
    for keys in (side, segment):
        sim = Simulation(config.load(PAPER, keys + ["time.T=0.5", "render.enabled=false"]), engine_name=driver)
        runs.append((sim.run().series(0).copy(), sim.field()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


# --- the stepping against its twin ----------------------------------------------------

MIXED = {
    # every kind of meeting: x0's Dirichlet segment holds the corner (0, 0), where y0 is Robin (the
    # x side's value wins); x1 is Robin with a Dirichlet window; y0 has two Robin segments of their
    # own constants, one holding the corner (1, 0) with x1's Robin (both ghosts); y1 is Dirichlet
    # (winning at (0, 1) over x0's Robin) with a Robin segment holding the corner (1, 1) (both ghosts)
    "x0": {"type": "robin", "C1": 0.1, "segments": [seg(0.0, 0.2, "dirichlet", C=0.4)]},
    "x1": {"type": "robin", "C2": -0.3, "segments": [seg(0.4, 0.6, "dirichlet", C=-0.1)]},
    "y0": {"segments": [seg(0.1, 0.3, "robin", C1=-0.2, C2=0.15), seg(0.7, 1.0, "robin", C1=0.3)]},
    "y1": {"type": "dirichlet", "C": 0.5, "segments": [seg(0.8, 1.0, "robin", C1=0.05, C2=-0.2)]},
}


def mixed(tmp_path):
    ic = np.random.default_rng(5).uniform(-1, 1, (31, 31))
    np.save(tmp_path / "ic.npy", ic)
    srcs = [{"strength": 0.01, "position": [1.0, 0.5]},  # on the Dirichlet window: it drops its shares
            {"strength": 0.02, "profile": "exp", "decay": 2.0, "position": [0.95, 0.99]}]
    return scenario(boundary=MIXED, initial={"type": "file", "path": str(tmp_path / "ic.npy")}, sources=srcs)


@pytest.mark.parametrize("driver", ["fused", "parallel", "gpu"])
def test_segments_step_as_the_numpy_twin(tmp_path, driver):
    sc = mixed(tmp_path)
    sim = Simulation(sc, engine_name=driver)
    n = 20
    sim.advance(n, observe_last=True)
    ref = twin(initial_field(sc), sc, n)
    got = sim.field()
    assert np.max(np.abs(got - ref)) < 1e-13
    # the window and the x0 segment hold their values, y1's Robin segment moves
    assert np.all(got[30, 12:19] == -0.1) and np.all(got[0, 0:7] == 0.4)
    assert np.all(got[1:24, 30] == 0.5) and np.all(got[25:30, 30] != 0.5)
    check_ledger(sim.series(0), sc, "f64")


# --- the ledger through a segment ----------------------------------------------------

def test_an_uncontrolled_run_loses_mass_only_through_a_dirichlet_segment():
    keys = ["control.mode=uncontrolled", "time.T=1.0", "render.enabled=false"]
    shut = Simulation(config.load(PAPER, keys)).run().series(0)
    rows = Simulation(config.load("configs/absorbing_window.toml", keys)).run().series(0)
    assert np.all(shut[:, engine.C_BOUNDARY_OUT] == 0.0)  # the walls alone pass nothing
    out = rows[:, engine.C_BOUNDARY_OUT]
    assert out[-1] > 0.01 * rows[-1, engine.C_SOURCE_IN] and np.all(np.diff(out) >= 0)  # C = 0 only absorbs
    res = check_ledger(rows, config.load("configs/absorbing_window.toml", keys), "f64")
    assert np.max(np.abs(res)) < 1e-15
    assert metrics.residuals(rows).shape == (len(rows),)


# --- second order, against an analytic solution ------------------------------------

OMEGA = math.pi / 4


def _mode_error(n):
    """u = exp(-k (pi^2 + w^2) t) sin(pi x) cos(w y) on [0, 1]^2, w = pi/4:
    zero on x = 0 and x = 1, zero flux on y = 0, and on y = 1
    du/dn = -w tan(w) u (Robin, C2 = -w tan w). Every condition comes from
    segments over a default that would be wrong: x0 is two Dirichlet
    segments, y1 a Robin segment over a Dirichlet side."""
    k = 1.0
    h = 1.0 / (n - 1)
    dt = 0.1 * h * h / k
    n_steps = 8 * ((n - 1) // 8) ** 2
    T = n_steps * dt
    x = np.arange(n) * h
    u0 = np.outer(np.sin(math.pi * x), np.cos(OMEGA * x))
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        np.save(f"{d}/u0.npy", u0)
        sc = config.from_dict({
            "grid": {"nx": n, "ny": n}, "time": {"T": T, "dt": dt}, "diffusion": {"k": k},
            "sensors": {"layout": "none"}, "control": {"period": dt},
            "initial": {"type": "file", "path": f"{d}/u0.npy"},
            "boundary": {
                "x0": {"segments": [seg(0.0, 0.5, "dirichlet"), seg(0.5 + h / 2, 1.0, "dirichlet")]},
                "x1": {"type": "dirichlet"},
                "y1": {"type": "dirichlet", "C": 5.0,
                       "segments": [seg(0.0, 1.0, "robin", C2=-OMEGA * math.tan(OMEGA))]}}})
        got = Simulation(sc).run().field()
    exact = math.exp(-k * (math.pi ** 2 + OMEGA ** 2) * T) * u0
    return h, math.sqrt(trapezoid_mass((got - exact) ** 2, h, h))


def test_segments_converge_to_an_analytic_solution_at_second_order():
    hs, errs = zip(*[_mode_error(n) for n in (17, 33, 65)])
    order = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    print("segment mode L2 errors", errs, "order", order)
    assert 1.9 <= order <= 2.1, (order, errs)


def test_a_dirichlet_segment_pair_holds_the_linear_steady_state(tmp_path):
    # both walls given by segments (x0 split in two): the linear profile
    # between them is a steady state of the scheme, so it stays to round-off
    a, b = 0.3, 1.1
    prof = a + (b - a) * (np.arange(31)[:, None] / 30) * np.ones((1, 31))
    np.save(tmp_path / "ic.npy", prof)
    sc = scenario(boundary={"x0": {"segments": [seg(0.0, 0.4, "dirichlet", C=a), seg(0.41, 1.0, "dirichlet", C=a)]},
                            "x1": {"type": "dirichlet", "C": 7.0, "segments": [seg(0.0, 1.0, "dirichlet", C=b)]}},
                  initial={"type": "file", "path": str(tmp_path / "ic.npy")})
    assert np.max(np.abs(Simulation(sc).run().field() - prof)) < 1e-13


def test_the_top_view_draws_a_segment_as_a_coloured_edge():
    from taichi_mas.render import colormap as cm
    from taichi_mas.render.layout import Layout
    from taichi_mas.render.raster import render_frame

    sc = config.load("configs/absorbing_window.toml")
    data = {"rho": np.zeros((31, 31)), "pos": np.array([[0.3, 0.3]]), "t": 0.0}
    im = render_frame(data, sc, text=False)
    lay = Layout(sc.render.width, sc.render.height, 1.0, 1.0)
    ink = np.array(cm.INK["dirichlet"])
    on = [lay.to_px([1.0, y]) for y in (0.25, 0.35, 0.45)]  # inside the window's range 0.2 .. 0.5
    off = [lay.to_px([1.0, y]) for y in (0.1, 0.7, 0.9)]
    assert all(np.abs(im[int(p[1]), int(p[0])].astype(int) - ink).max() <= 8 for p in on)
    assert all(np.abs(im[int(p[1]), int(p[0])].astype(int) - ink).max() > 60 for p in off)
    plain = render_frame(data, config.load(PAPER), text=False)
    assert all(np.abs(plain[int(p[1]), int(p[0])].astype(int) - ink).max() > 60 for p in on)
