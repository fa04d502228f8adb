"""Control laws of the user's own (taichi_mas.controllers, docs/model.md §14).

The interface is complete if the built-in law, written against it
(taichi_mas.laws.CVT, from the observation alone), reproduces the built-in
run: measured 2.9e-15 (exact cells) and 3.6e-15 (Gabriel cells) of the peak
sensor sum over the paper's run; the bound is 1e-12. Then what a controller
may get wrong: each mistake stops the run naming the controller, the
member, the time and the array.
"""

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from conftest import save_in_another_process

from taichi_mas import config, engine
from taichi_mas.controllers import ControllerError
from taichi_mas.simulation import Simulation

PAPER = "configs/paper_icma05.toml"
QUIET = ["render.enabled=false"]
CVT = ["control.controller=taichi_mas.laws:CVT"]


def close_to_builtin(keys, driver=None):
    a = Simulation(config.load(PAPER, QUIET + keys)).run().series(0)
    sim = Simulation(config.load(PAPER, QUIET + keys + CVT), engine_name=driver)
    b = sim.run().series(0)
    peak = np.max(a[:, engine.C_SUM])
    assert np.max(np.abs(a[:, engine.C_SUM] - b[:, engine.C_SUM])) <= 1e-12 * peak
    R = 4
    for r in range(R):
        for col in (engine.R_X, engine.R_Y, engine.R_U):
            c = engine.N_BASE + engine.N_PER_ROBOT * r + col
            assert np.max(np.abs(a[:, c] - b[:, c])) <= 1e-12 * max(np.max(np.abs(a[:, c])), 1.0)
    return sim


@pytest.mark.parametrize("model", ["exact", "gabriel"])
def test_the_cvt_law_as_a_controller_reproduces_the_builtin_run(model):
    sim = close_to_builtin([f"voronoi.model={model}"])
    assert sim.engine == "parallel"  # auto: a controller needs a driver that stops mid-step


def test_the_gpu_driver_calls_the_controller_too():
    close_to_builtin(["time.T=1.0"], driver="gpu")


def test_before_its_first_update_a_sensor_is_in_no_cell():
    # t_react = 0.25 s is no multiple of the period (0.1 s): the robots are
    # active from step 125 and the first update is at step 150; in between the
    # built-in law releases nothing (no cell holds a sensor), and so must the
    # Python law (obs.labels = -1 then)
    sim = close_to_builtin(["time.T=0.6", "robots.t_react=0.25"])
    u = sim.series(0)[:, engine.N_BASE + engine.R_U]
    assert np.all(u[125:150] == 0) and u[150] > 0


def write_law(tmp_path, body: str, name="law.py"):
    (tmp_path / name).write_text(textwrap.dedent(body))
    return str(tmp_path / name)


HELD = """
    import numpy as np
    from taichi_mas.laws import CVT, mean_reading

    class Held(CVT):
        '''the CVT law with its release rates fixed at each update (no release method)'''
        release = None

        def __init__(self, gain):
            self.gain = gain
            self.updates = 0

        def reset(self, obs):
            self.first = obs.step

        def update(self, obs):
            self.updates += 1
            out = super().update(obs)
            out["release"] = np.maximum(0.0, self.gain * mean_reading(obs))
            return out
"""


def test_a_release_returned_by_update_is_held_until_the_next_update(tmp_path):
    path = write_law(tmp_path, HELD)
    sc = config.load(PAPER, QUIET + ["time.T=1.0", f"control.controller={path}:Held", "control.params.gain=0.05"])
    sim = Simulation(sc).run()
    rows = sim.series(0)
    hook = sim.driver.hook
    assert hook.obj.first == 0 and hook.obj.updates == 9  # t = 0.2, 0.3, .., 1.0
    u = rows[:, engine.N_BASE + engine.R_U]
    react, period = sc.react_step, sc.period_steps
    assert np.all(u[:react] == 0) and u[react] > 0
    assert react % period == 0
    for n in range(react, len(u)):  # constant between updates, changing at them
        assert u[n] == u[n // period * period]
    assert u[react + period] != u[react]
    sim.reset()  # from t = 0 again: a fresh controller (reset() and update() called anew)
    np.testing.assert_array_equal(sim.run().series(0), rows)
    assert sim.driver.hook.obj.updates == 9


def test_a_checkpoint_keeps_the_controller_state(tmp_path):
    # the controller counts its updates; a run saved half-way in another
    # process and resumed here goes on with that count and the same
    # numbers, bit for bit (the file controller's module name is the same
    # in both processes)
    from taichi_mas import checkpoint

    path = write_law(tmp_path, HELD)
    keys = QUIET + ["time.T=1.0", f"control.controller={path}:Held", "control.params.gain=0.05"]
    sc = config.load(PAPER, keys)
    whole = Simulation(sc).run().series(0).copy()
    save_in_another_process(PAPER, tmp_path / "c.pkl", 320, keys)
    again = Simulation(sc)
    checkpoint.restore(again, [], checkpoint.read(tmp_path / "c.pkl"))
    assert again.driver.hook.obj.updates == 5  # t = 0.2 .. 0.6
    again.advance(again.n_total - again.n, observe_last=True)
    np.testing.assert_array_equal(again.series(0), whole)
    assert again.driver.hook.obj.updates == 9


STEER = """
import numpy as np

class Centre:
    # every robot to the middle of the domain; the built-in release law
    def update(self, obs):
        self.calls = getattr(self, "calls", 0) + 1
        return {"target": np.full(obs.robot_xy.shape, 0.5)}
"""


def test_the_targets_take_effect_and_a_step_is_not_asked_twice(tmp_path):
    path = write_law(tmp_path, STEER)
    sc = config.load(PAPER, QUIET + ["time.T=2.0", f"control.controller={path}:Centre"])
    sim = Simulation(sc)
    sim.advance(150)
    sim.observe()  # step 150, an update: then advance does step 150 again, without asking again
    sim.advance(sim.n_total - sim.n, observe_last=True)
    rows = sim.series(0)
    assert sim.driver.hook.obj.calls == 19  # t = 0.2, 0.3, .., 2.0
    for r in range(4):
        base = engine.N_BASE + engine.N_PER_ROBOT * r
        assert np.all(rows[100:, base + engine.R_CX] == 0.5) and np.all(rows[100:, base + engine.R_CY] == 0.5)
        d = np.hypot(rows[:, base + engine.R_X] - 0.5, rows[:, base + engine.R_Y] - 0.5)
        assert d[-1] < 0.5 * d[0]  # on its way to the middle (a PD law with damping, a_max = 1)
    plain = Simulation(sc).run().series(0)
    np.testing.assert_array_equal(plain, rows)


BAD = {
    "raises": ("raise ValueError('no cell for robot 3')", "update() raised ValueError at t = 0.2 s (step 100): "
               "no cell for robot 3"),
    "not a dict": ("return obs.robot_xy", "returned ndarray, not a dict with a 'target'"),
    "shape": ("return {'target': obs.robot_xy[:, :3]}", "target has shape (1, 3, 2); expected (1, 4, 2)"),
    "nan": ("t = obs.robot_xy.copy(); t[0, 2, 1] = float('nan'); return {'target': t}",
            "member 0: target of robot 3 = (0.66, nan) is not finite"),
    "outside": ("t = obs.robot_xy.copy(); t[0, 1] = (0.5, 1.5); return {'target': t}",
                "member 0: target of robot 2 = (0.5, 1.5) lies outside the domain [0, 1] x [0, 1]"),
    "negative release": ("return {'target': obs.robot_xy, 'release': -obs.robot_xy[..., 0]}",
                         "member 0: release of robot 1 = -0.33 is negative"),
}


@pytest.mark.parametrize("case", BAD)
def test_a_controller_that_goes_wrong_stops_the_run_naming_it(tmp_path, case):
    line, words = BAD[case]
    path = write_law(tmp_path, f"class Bad:\n    def update(self, obs):\n        {line}\n")
    sc = config.load(PAPER, QUIET + ["time.T=0.4", f"control.controller={path}:Bad"])
    with pytest.raises(ControllerError) as e:
        Simulation(sc).run()
    msg = str(e.value)
    assert msg.startswith(f"controller {path}:Bad: ") and words in msg and "\n" not in msg, msg


def test_the_command_prints_one_line_and_writes_nothing(tmp_path):
    path = write_law(tmp_path, "class Bad:\n    def update(self, obs):\n        return {'target': 2 * obs.robot_xy}\n")
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "taichi_mas.cli", "run", PAPER, "--out", str(out), "--set",
                        f"control.controller={path}:Bad"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 3, r.stderr
    err = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "lies outside the domain" in err[0] and "Traceback" not in r.stderr
    assert not (out / "summary.json").exists() and not (out / "series.csv").exists()


@pytest.mark.parametrize("keys,words", [
    (["control.controller=taichi_mas.laws"], "must be 'module.path:Class'"),
    (["control.controller=taichi_mas.laws:Nope"], "taichi_mas.laws has no class Nope"),
    (["control.controller=no/such/file.py:Law"], "no file"),
    (["control.controller=taichi_mas.laws:CVT", "control.mode=uniform"], "leave control.mode = 'cvt'"),
    (["control.params.gain=2"], "control.params is for control.controller"),
    (["control.controller=taichi_mas.laws:CVT", "run.engine=fused"], r"--set run.engine=fused: .*cannot stop mid-step"),
])
def test_a_bad_controller_config_is_refused_before_the_run(keys, words):
    with pytest.raises(config.ConfigError, match=words):
        Simulation(config.load(PAPER, QUIET + keys))


def test_unknown_params_are_refused_naming_the_key(tmp_path):
    path = write_law(tmp_path, HELD)
    with pytest.raises(config.ConfigError, match=r"control.params: Held\(\*\*params\) raised TypeError"):
        Simulation(config.load(PAPER, QUIET + [f"control.controller={path}:Held", "control.params.gian=0.05"]))


MINE = '''import os
import signal

from taichi_mas.laws import CVT


class Mine(CVT):
    """the CVT law under a name of the user's; at step 500 it presses Ctrl-C (once: a resumed run is past it)"""

    def update(self, obs):
        if obs.step == 500:
            os.kill(os.getpid(), signal.SIGINT)
        return super().update(obs)
'''


def test_a_run_keeps_its_controller_file_for_resume_from_anywhere(tmp_path):
    # the run is made in the law's folder; the rest from another folder,
    # with the law's file gone: the run folder's copy serves
    import os
    from pathlib import Path

    work, elsewhere = tmp_path / "work", tmp_path / "elsewhere"
    work.mkdir()
    elsewhere.mkdir()
    (work / "my_law.py").write_text(MINE)
    (work / "my_scenario.toml").write_text(Path(PAPER).read_text())
    env = {**os.environ, "MPLBACKEND": "Agg"}
    cli = [sys.executable, "-m", "taichi_mas.cli"]
    keys = ["--set", "control.controller=my_law.py:Mine", "--set", "time.T=2", "--set", "run.checkpoint_every=0",
            "--set", "render.snapshots=[]", "--no-render", "--quiet"]
    r = subprocess.run([*cli, "run", "my_scenario.toml", *keys, "--out", "out"], cwd=work, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 130, r.stderr
    hint = r.stderr.strip().splitlines()[-1].split("resume with: ")[1]
    assert hint.startswith("taichi-mas run --resume /"), hint  # a command that holds from any folder
    (work / "my_law.py").unlink()
    run_dir = work / "out"
    copy = run_dir / "controller" / "my_law.py"
    assert copy.read_text() == MINE
    # a copy changed since the run is refused in one line, naming it and the record of its hash
    copy.write_text(MINE + "# edited\n")
    r = subprocess.run([*cli, *hint.split()[1:]], cwd=elsewhere, env=env, capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert f"{copy}: changed since the run" in r.stderr and "source.json" in r.stderr
    copy.write_text(MINE)
    r = subprocess.run([*cli, *hint.split()[1:]], cwd=elsewhere, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads((run_dir / "controller" / "source.json").read_text())["from"] == str((work / "my_law.py").resolve())
    for args in (["plot", str(run_dir)], ["compare", str(run_dir), str(run_dir), "--out", str(elsewhere / "cmp")]):
        r = subprocess.run([*cli, *args], cwd=elsewhere, env=env, capture_output=True, text=True)
        assert r.returncode == 0, (args, r.stderr)


def test_the_figures_of_a_run_with_a_law_of_its_own_name_the_law_not_the_paper(tmp_path, monkeypatch):
    from taichi_mas.render import figures
    from taichi_mas.runner import run_scenario

    sc = config.load(PAPER, QUIET + ["time.T=1.0", "render.snapshots=[0.6, 1.0]"] + CVT)  # a frame, the cells
    run_scenario(sc, tmp_path, quiet=True, render=False)
    seen, real = [], figures._save

    def save(fig, path):  # every title, text and legend entry of the figure
        for ax in fig.axes:
            seen.append(ax.get_title())
            if ax.get_legend() is not None:
                seen.extend(t.get_text() for t in ax.get_legend().get_texts())
        seen.extend(t.get_text() for t in fig.texts)
        if fig._suptitle is not None:
            seen.append(fig._suptitle.get_text())
        return real(fig, path)

    monkeypatch.setattr(figures, "_save", save)
    assert figures.plot_dir(tmp_path)
    assert not [t for t in seen if "Fig." in t or "deployment methods" in t or "moving robots" in t], seen
    assert any(t.startswith("CVT (taichi_mas.laws)") for t in seen), seen
