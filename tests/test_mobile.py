"""Moving sensors (taichi_mas/mobile.py, docs/model.md §5.1).

A group that stays put goes through all the moving machinery (positions
computed each step, tiles re-sorted at each update, bilinear readings) and
must reproduce the static layout bit for bit; a group on a path agrees with
the NumPy reference, which moves its own sensors; a steered group follows
the double integrator written out here; checkpoints keep the sensors where
they were; mistakes are refused in one line naming the key.
"""

import textwrap

import numpy as np
import pytest
from conftest import save_in_another_process

from taichi_mas import checkpoint, config, engine, layouts, mobile, reference
from taichi_mas.config import ConfigError
from taichi_mas.controllers import ControllerError
from taichi_mas.reference.network import bilinear_stencil
from taichi_mas.simulation import Simulation

PAPER = "configs/paper_icma05.toml"
QUIET = ["render.enabled=false"]
A, Z = 1 / 30, 29 / 30  # the paper's mesh: 29 x 29 sensors from 1/30 to 29/30
MESH = f"nx=29, ny=29, x_range=[{A!r}, {Z!r}], y_range=[{A!r}, {Z!r}]"
# the paper's mesh as one group whose path has a leg of length 0: it moves, and stays put
STAYS = ["sensors.layout=none", f"sensors.groups=[{{{MESH}, waypoints=[[{A!r}, {A!r}]], speed=0.3}}]"]
# a coarse static mesh and a column of 15 sensors sweeping right, then up, resting from t = 0.83 s
SWEEP = ["sensors.nx=8", "sensors.ny=8",
         "sensors.groups=[{nx=1, ny=15, x_range=[0.05, 0.05], y_range=[0.05, 0.75], "
         "waypoints=[[0.9, 0.05], [0.9, 0.2]], speed=1.2}]"]


@pytest.mark.parametrize("driver,model", [("parallel", "exact"), pytest.param("parallel", "gabriel", marks=pytest.mark.slow),
                                          ("gpu", "exact")])
def test_a_group_that_stays_put_reproduces_the_static_layout_bit_for_bit(driver, model):
    keys = QUIET + ["time.T=0.6", f"voronoi.model={model}"]  # 5 cell updates
    a = Simulation(config.load(PAPER, keys), engine_name=driver).run().series(0)
    sim = Simulation(config.load(PAPER, keys + STAYS), engine_name=driver)
    assert sim.shape.moving_sensors and not sim.shape.sensors_on_nodes  # the moving path, bilinear readings
    b = sim.run().series(0)
    np.testing.assert_array_equal(a, b)


def test_a_sweeping_group_matches_the_numpy_reference():
    sc = config.load(PAPER, QUIET + ["time.T=0.5"] + SWEEP)
    ref = reference.run(sc)
    sim = Simulation(sc)
    assert sim.engine == "parallel"
    rows = sim.run().series(0)
    assert np.max(np.abs(np.diff(ref["sensor_sum"]))) > 0
    np.testing.assert_allclose(rows[:, engine.C_SUM], ref["sensor_sum"], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(rows[:, engine.C_MASS], ref["mass"], rtol=1e-12, atol=1e-16)
    for r in range(sc.n_robots):
        base = engine.N_BASE + engine.N_PER_ROBOT * r
        np.testing.assert_allclose(rows[:, base + engine.R_X], ref["pos"][:, r, 0], atol=1e-12)
        np.testing.assert_allclose(rows[:, base + engine.R_U], ref["release"][:, r], rtol=1e-12, atol=1e-16)


@pytest.mark.parametrize("driver,precision", [("parallel", "f64"), ("gpu", "f64"),
                                              pytest.param("parallel", "f32", marks=pytest.mark.slow)])
def test_the_sensors_are_where_their_path_says_and_read_the_field_there(driver, precision, request):
    if precision == "f32":
        request.getfixturevalue("f32")  # the stencil's snap in f64 in an f32 run too
    sc = config.load(PAPER, QUIET + ["time.T=1.0"] + SWEEP)
    sim = Simulation(sc, engine_name=driver)
    for n in (0, 137, 400, 500):
        sim.advance(n - sim.n)
        q = mobile.positions(sim.st)
        want = layouts.path_group_positions(sc, sim.t)
        np.testing.assert_allclose(q, want, rtol=0, atol=1e-15)
        i0, j0, tx, ty = bilinear_stencil(sc, q)  # the kernel's stencil, by its NumPy twin
        ij, tt = np.stack([i0, j0], 1), np.stack([tx, ty], 1)
        S = len(q)
        np.testing.assert_array_equal(sim.st.sensor_ij.to_numpy()[:S], ij)
        np.testing.assert_array_equal(sim.st.sensor_t.to_numpy()[:S], tt)
        rows = sim.observe()
        f = sim.field(0)
        i0, j0, tx, ty = ij[:, 0], ij[:, 1], tt[:, 0], tt[:, 1]
        by_hand = ((1 - tx) * (1 - ty) * f[i0, j0] + tx * (1 - ty) * f[i0 + 1, j0]
                   + (1 - tx) * ty * f[i0, j0 + 1] + tx * ty * f[i0 + 1, j0 + 1])
        tol = 1e-15 if precision == "f64" else 1e-6  # f32: the field and the reading are rounded to f32
        np.testing.assert_allclose(sim.readings()[0], by_hand, rtol=tol, atol=1e-18 if precision == "f64" else 1e-9)
        assert rows[0, engine.C_SUM] == pytest.approx(by_hand.sum(), rel=1e-13 if precision == "f64" else 1e-5)
    np.testing.assert_allclose(q[-15:, 0], 0.9, atol=1e-15)  # the column went right, then up, and rests
    np.testing.assert_allclose(q[-15:, 1].min(), 0.2, atol=1e-15)


STEER = """
import numpy as np
from taichi_mas.laws import CVT

class Scout(CVT):
    '''the paper's law for the robots; the steered sensors to a point the params give'''
    def __init__(self, x, y):
        self.goal = (x, y)
        self.seen = []

    def update(self, obs):
        out = super().update(obs)
        tgt = obs.sensor_xy.copy()
        tgt[obs.sensor_steered] = self.goal
        self.seen.append(obs.sensor_xy[obs.sensor_steered].copy())
        out["sensor_target"] = tgt
        return out
"""


def steered_keys(tmp_path, body=STEER, cls="Scout"):
    (tmp_path / "scout.py").write_text(textwrap.dedent(body))
    return QUIET + ["time.T=0.6", "sensors.nx=8", "sensors.ny=8", f"control.controller={tmp_path / 'scout.py'}:{cls}",
                    "control.params.x=0.8", "control.params.y=0.7",
                    "sensors.groups=[{points=[[0.1, 0.1], [0.2, 0.1]], steer='controller', k_p=2.0, k_v=1.5, a_max=1.2}]"]


def test_steered_sensors_take_the_double_integrator_step_to_their_target(tmp_path):
    sc = config.load(PAPER, steered_keys(tmp_path))
    sim = Simulation(sc)
    sim.run()
    # by hand: still until the first update (t_react), then F = -k_p (q - goal) - k_v v, |F| <= a_max,
    # v += F dt, q += v dt, at every step after it
    q = np.array([[0.1, 0.1], [0.2, 0.1]])
    v = np.zeros_like(q)
    goal = np.array([0.8, 0.7])
    dt = sc.time.dt
    for n in range(sc.n_steps):
        if n >= sc.react_step:
            f = -2.0 * (q - goal) - 1.5 * v
            norm = np.linalg.norm(f, axis=1, keepdims=True)
            f = np.where(norm > 1.2, f * (1.2 / np.where(norm > 0, norm, 1.0)), f)
            v = v + f * dt
            q = q + v * dt
    got = mobile.positions(sim.st)[-2:]
    np.testing.assert_allclose(got, q, rtol=0, atol=1e-14)
    assert np.linalg.norm(got[0] - [0.1, 0.1]) > 0.05
    seen = sim.driver.hook.obj.seen  # the controller saw them move, update by update
    assert len(seen) == 5 and np.all(np.diff([s[0, 0] for s in seen]) > 0)
    np.testing.assert_array_equal(mobile.positions(sim.st)[:64], layouts.layout_positions(sc))  # the mesh stays


# slow: a checkpoint holds every State field, the sensors' among them (tests/test_checkpoint.py checks a
# resume by default); these check that the moving sensors' are all it needs
@pytest.mark.parametrize("kind", [pytest.param("path", marks=pytest.mark.slow),
                                  pytest.param("steered", marks=pytest.mark.slow)])
def test_a_checkpoint_keeps_the_sensors_where_they_were(tmp_path, kind):
    keys = (QUIET + SWEEP if kind == "path" else steered_keys(tmp_path)) + ["time.T=1.0"]  # saved at step 333
    sc = config.load(PAPER, keys)
    whole = Simulation(sc).run().series(0).copy()
    save_in_another_process(PAPER, tmp_path / "c.pkl", 333, keys)
    again = Simulation(sc)
    checkpoint.restore(again, [], checkpoint.read(tmp_path / "c.pkl"))
    again.advance(again.n_total - again.n, observe_last=True)
    np.testing.assert_array_equal(again.series(0), whole)


@pytest.mark.parametrize("keys,words", [
    (SWEEP + ["run.engine=fused"], "--set run.engine=fused: run.engine = 'fused' runs each member's steps apart"),
    (["sensors.groups=[{points=[[0.5, 0.5]], steer='controller'}]"], "needs control.controller"),
    (["sensors.groups=[{points=[[0.5, 0.5], [0.9, 0.5]], waypoints=[[0.7, 0.5]], speed=1.0}]"],
     "waypoints[0] = (0.7, 0.5) takes the group's sensor 1 (from 0) to (1.1"),
    (["sensors.groups=[{points=[[0.5, 0.5]], waypoints=[[0.5, 1.2]], speed=1.0}]"], "outside the domain"),
    (["sensors.groups=[{points=[[0.5, 0.5]], nx=2, ny=2}]"], "gives both points and a mesh"),
    (["sensors.groups=[{speed=1.0}]"], "needs its sensors"),
    (["sensors.groups=[{points=[[0.5, 0.5]], steer='driven'}]"], "is not one of 'path', 'controller'"),
    (["sensors.groups=[{points=[[1.5, 0.5]]}]"], "sensors.groups.0.points[0] = (1.5, 0.5) lies outside"),
    (["sensors.groups=[{nx=2, ny=2}]"], "sensors.groups.0.x_range = [0.0, 0.0] must be [first, last]"),
    (["sensors.groups=[{points=[[0.5, 0.5]], waypoints=[[0.6, 0.5]]}]"], "has waypoints and speed = 0"),
    (["sensors.groups=[{points=[[0.5, 0.5]], waypoints=[[0.6, 0.5]], speed=1.0, k_p=5.0}]"], "sets k_p, which steer"),
])
def test_a_bad_group_is_refused_naming_the_key(keys, words):
    with pytest.raises(ConfigError) as e:
        sc = config.load(PAPER, QUIET + keys)
        Simulation(sc)
    assert words in str(e.value), str(e.value)
    named = {"run.engine"} if "fused" in words else {k for k in e.value.keys if k.startswith("sensors.groups.0.")}
    assert named & set(e.value.keys), e.value.keys  # the key at fault, for the --set rewording


def test_a_batch_with_moving_sensors_shares_t_react_and_steered_members_run_alone(tmp_path):
    a = config.load(PAPER, QUIET + SWEEP)
    b = config.load(PAPER, QUIET + SWEEP + ["robots.t_react=0.4"])
    with pytest.raises(ConfigError, match="robots.t_react, where sensors move"):
        Simulation([a, b])
    s = config.load(PAPER, steered_keys(tmp_path))
    with pytest.raises(ConfigError, match="each such member runs alone"):
        Simulation([s, config.load(PAPER, steered_keys(tmp_path))])


BAD_TARGETS = {
    "shape": "out['sensor_target'] = obs.sensor_xy[:3]",
    "outside": "out['sensor_target'] = np.where(obs.sensor_steered[:, None], 2.0, obs.sensor_xy)",
    "nan": "out['sensor_target'] = np.full(obs.sensor_xy.shape, np.nan)",
}


@pytest.mark.parametrize("case", sorted(BAD_TARGETS))
def test_a_bad_sensor_target_stops_the_run_naming_it(tmp_path, case):
    body = f"""
    import numpy as np
    from taichi_mas.laws import CVT

    class Bad(CVT):
        def __init__(self, x, y):
            pass

        def update(self, obs):
            out = super().update(obs)
            {BAD_TARGETS[case]}
            return out
    """
    sim = Simulation(config.load(PAPER, steered_keys(tmp_path, body, "Bad")))
    with pytest.raises(ControllerError) as e:
        sim.run()
    msg = str(e.value)
    assert "sensor_target" in msg and "t = 0.2 s (step 100)" in msg and "Bad" in msg, msg
    assert {"shape": "has shape (3, 2)", "outside": "lies outside the domain", "nan": "is not finite"}[case] in msg


def test_a_sensor_target_without_steered_sensors_is_refused(tmp_path):
    body = STEER.replace("tgt[obs.sensor_steered] = self.goal", "")
    (tmp_path / "scout.py").write_text(body)
    sim = Simulation(config.load(PAPER, QUIET + ["time.T=0.4", f"control.controller={tmp_path / 'scout.py'}:Scout",
                                                 "control.params.x=0.5", "control.params.y=0.5"]))
    with pytest.raises(ControllerError, match="no sensor group has steer = 'controller'"):
        sim.run()


def test_the_example_config_sweeps_the_domain_and_its_snapshots_say_where(tmp_path):
    from taichi_mas.runner import run_scenario

    sc = config.load("configs/sensor_sweep.toml", QUIET + ["time.T=0.5", "render.snapshots=[0.25, 0.5]"])
    run_scenario(sc, tmp_path, quiet=True, render=False)
    with np.load(tmp_path / "snapshots.npz") as z:
        assert z["sensor_xy"].shape == (3, 29, 2)
        for k, t in enumerate(z["t"]):
            np.testing.assert_allclose(z["sensor_xy"][k], layouts.path_group_positions(sc, t), atol=1e-15)
        assert z["sensor_xy"][-1, 0, 0] == pytest.approx(A + 0.25, abs=1e-12)  # 0.5 per second for 0.5 s


def test_the_parallel_driver_sorts_the_moved_sensors_into_tiles_at_each_update():
    # at an update the tiles and sensor order are those of where the sensors
    # are then: sorting them again at that moment changes nothing (a sensor
    # outside its tile would still be assigned right, by a slower path whose
    # sums run in no fixed order)
    from taichi_mas import binning

    sc = config.load(PAPER, QUIET + ["time.T=1.0"] + SWEEP)
    sim = Simulation(sc)
    sim.advance(300)
    sim.observe()  # items 1-4 of step 300, a cell update
    bn = binning.binner(sim.st)
    at_update = bn.sperm.to_numpy().copy(), bn.sstart.to_numpy().copy()
    bn.refresh(sim.st)
    np.testing.assert_array_equal(bn.sperm.to_numpy(), at_update[0])
    np.testing.assert_array_equal(bn.sstart.to_numpy(), at_update[1])
    start = Simulation(config.load(PAPER, QUIET + ["time.T=1.0"] + SWEEP))  # the order at t = 0 is another
    sb = binning.binner(start.st)
    assert not np.array_equal(sb.sstart.to_numpy(), at_update[1])
