"""The two example laws of taichi_mas.laws (docs/model.md §14) and
`taichi-mas compare`: each law's arithmetic re-derived by hand on a made-up
observation, each law's config run, and the compare table read back
against the runs' own summaries."""

import json
import subprocess
import sys

import numpy as np
import pytest

from taichi_mas import config, engine, metrics
from taichi_mas.controllers import Observation
from taichi_mas.laws import AboveBand, PIRelease
from taichi_mas.simulation import Simulation

QUIET = ["render.enabled=false"]


def observation(readings, labels, active=(True,), step=0, dt=0.5):
    """Two robots, four sensors on a line: sensors 0-1 in cell 0, 2-3 in cell 1 (labels)."""
    readings = np.array(readings, dtype=np.float64).reshape(1, 4)
    return Observation(
        t=step * dt, step=step, dt=dt, domain=(1.0, 1.0),
        sensor_xy=np.array([[0.1, 0.5], [0.3, 0.5], [0.6, 0.5], [0.9, 0.5]]),
        readings=readings, robot_xy=np.array([[[0.2, 0.4], [0.8, 0.4]]]), robot_v=np.zeros((1, 2, 2)),
        labels=np.array([labels]), cells=None, due=np.array([True]), active=np.array(active),
        K_c=np.array([2.0]), safe_band=np.array([[-0.001, 0.02]]), sensor_steered=np.zeros(4, dtype=bool))


def test_pi_release_adds_the_integral_of_the_cell_mean_and_holds_it_at_zero_or_more():
    law = PIRelease(K_i=3.0)
    cells = [0, 0, 1, 1]
    law.reset(observation([0, 0, 0, 0], cells))
    # step 1: means 0.2 and -0.1; integrals 0.1 and max(0, -0.05) = 0
    u = law.release(observation([0.1, 0.3, -0.1, -0.1], cells, step=1))
    np.testing.assert_allclose(u, [[2.0 * 0.2 + 3.0 * 0.1, 0.0]], rtol=1e-15)
    # step 2: means 0.4 and 0.2; integrals 0.1 + 0.2 and 0 + 0.1
    u = law.release(observation([0.4, 0.4, 0.2, 0.2], cells, step=2))
    np.testing.assert_allclose(u, [[2.0 * 0.4 + 3.0 * 0.3, 2.0 * 0.2 + 3.0 * 0.1]], rtol=1e-15)
    np.testing.assert_allclose(law.integral, [[0.3, 0.1]], rtol=1e-15)
    # a member not yet active (before t_react) holds no integral
    law.release(observation([0.4, 0.4, 0.2, 0.2], cells, active=(False,), step=3))
    np.testing.assert_allclose(law.integral, [[0.0, 0.0]])
    with pytest.raises(ValueError, match="K_i"):
        PIRelease(K_i=-1.0)


def test_above_band_weighs_only_the_excess_and_a_safe_cell_keeps_its_robot():
    obs = observation([0.02, 0.05, 0.01, 0.019], [0, 0, 1, 1])  # safe_max 0.02: only sensor 1 is above it
    target = AboveBand().update(obs)["target"]
    np.testing.assert_allclose(target[0, 0], [0.3, 0.5], rtol=1e-15)  # all the excess at sensor 1
    np.testing.assert_array_equal(target[0, 1], obs.robot_xy[0, 1])  # no excess: the robot's own place
    obs = observation([0.03, 0.05, 0.0, 0.0], [0, 0, 1, 1])  # excesses 0.01 and 0.03
    np.testing.assert_allclose(AboveBand().update(obs)["target"][0, 0], [(0.01 * 0.1 + 0.03 * 0.3) / 0.04, 0.5],
                               rtol=1e-14)


def test_pi_release_without_its_integral_is_the_paper_law():
    keys = QUIET + ["time.T=0.5"]
    a = Simulation(config.load("configs/paper_icma05.toml", keys)).run().series(0)
    b = Simulation(config.load("configs/pi_release.toml", keys + ["control.params.K_i=0"])).run().series(0)
    peak = np.max(a[:, engine.C_SUM])
    assert np.max(np.abs(a[:, engine.C_SUM] - b[:, engine.C_SUM])) <= 1e-12 * peak


@pytest.mark.parametrize("name", ["pi_release", "above_band"])
def test_each_law_config_runs_and_steers_otherwise_than_the_paper(name):
    keys = QUIET + ["time.T=1.0"]
    a = Simulation(config.load("configs/paper_icma05.toml", keys)).run().series(0)
    sim = Simulation(config.load(f"configs/{name}.toml", keys))
    b = sim.run().series(0)
    assert sim.engine == "parallel"
    col = engine.N_BASE + engine.R_U if name == "pi_release" else engine.N_BASE + engine.R_X
    # PI releases more once the integral builds; AboveBand's robot 1 goes elsewhere
    assert np.max(np.abs(a[:, col] - b[:, col])) > 1e-3 * np.max(np.abs(a[:, col]))
    assert metrics.ledger(b)["max_residual"] < 1e-15


def test_compare_tables_each_runs_own_numbers(tmp_path):
    runs = ["renders/paper_icma05/cvt", "renders/paper_icma05/uniform"]
    out = subprocess.run([sys.executable, "-m", "taichi_mas.cli", "compare", *runs, "--out", str(tmp_path)],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    table = json.loads((tmp_path / "compare.json").read_text())
    for key, d in zip(table, runs):
        s = json.loads(open(f"{d}/summary.json").read())
        assert table[key]["final / peak of the sensor sum"] == s["final_over_peak"]
        assert table[key]["neutraliser released"] == s["ledger"]["released"]
        assert table[key]["safe share at the end"] == s["final_safe_fraction"]
    assert list(table) == ["paper_icma05", "paper_icma05/uniform"]
    md = (tmp_path / "compare.md").read_text()
    assert "| paper_icma05 | `cvt` | 34.0% |" in md and "never" in md  # uniform never reaches 90 % safe
    assert (tmp_path / "sensor_sum.png").stat().st_size > 10_000
    assert (tmp_path / "metrics.png").stat().st_size > 10_000  # both runs in the panels of a run's metrics.png


def test_compare_refuses_a_folder_that_is_not_a_run(tmp_path):
    out = subprocess.run([sys.executable, "-m", "taichi_mas.cli", "compare", str(tmp_path), "--out", str(tmp_path / "o")],
                         capture_output=True, text=True)
    assert out.returncode == 2
    lines = [ln for ln in out.stderr.splitlines() if not ln.startswith("[Taichi]")]
    assert len(lines) == 1 and "is not a run folder" in lines[0], out.stderr
    assert not (tmp_path / "o").exists()


def test_compare_keeps_every_run_and_refuses_an_out_that_is_a_file(tmp_path):
    cvt = "renders/paper_icma05/cvt"
    out = subprocess.run([sys.executable, "-m", "taichi_mas.cli", "compare", cvt, cvt, cvt, "--out", str(tmp_path / "o")],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    table = json.loads((tmp_path / "o" / "compare.json").read_text())
    assert list(table) == ["paper_icma05", "paper_icma05/cvt", "paper_icma05/cvt #2"]
    (tmp_path / "f").write_text("")
    out = subprocess.run([sys.executable, "-m", "taichi_mas.cli", "compare", cvt, "--out", str(tmp_path / "f")],
                         capture_output=True, text=True)
    lines = [ln for ln in out.stderr.splitlines() if not ln.startswith("[Taichi]")]
    assert out.returncode != 0 and len(lines) == 1 and "is a file" in lines[0], out.stderr
