"""Bad input gets a message naming the key and the fix; good input loads."""

import math
import subprocess
import sys
from pathlib import Path

import pytest

from taichi_mas import config
from taichi_mas.config import ConfigError

PAPER = "configs/paper_icma05.toml"


def test_paper_config_loads_with_the_papers_values():
    sc = config.load(PAPER)
    assert (sc.grid.nx, sc.grid.ny, sc.hx) == (31, 31, 1 / 30)
    assert sc.n_steps == 2500 and sc.substeps == 1 and sc.period_steps == 50 and sc.react_step == 100
    assert sc.sources[0].strength == pytest.approx(20 / 900)
    assert sc.robot_positions == ((0.33, 0.33), (0.33, 0.66), (0.66, 0.33), (0.66, 0.66))


def test_field_only_config_is_valid(tmp_path):
    p = tmp_path / "f.toml"
    p.write_text("[grid]\nnx = 41\nny = 21\n[sensors]\nlayout = 'none'\n")
    sc = config.load(p)
    assert sc.n_robots == 0 and sc.grid.nx == 41


@pytest.mark.parametrize("text,needle", [
    ("[grid]\nnxx = 3\n", "unknown key 'grid.nxx'; did you mean 'grid.nx'?"),
    ("[gird]\nnx = 3\n", "unknown key 'gird'; did you mean 'grid'?"),
    ("[grid]\nnx = 'many'\n", "grid.nx must be an integer"),
    ("[grid]\nnx = 2\n", "grid.nx = 2 must be >= 3"),
    ("[time]\ndt = -1.0\n", "time.dt = -1.0 must be > 0"),
    ("[time]\nT = 1.0\ndt = 0.3\n", "not a whole number of time.dt"),
    ("[control]\nmode = 'cvtt'\n", "did you mean 'cvt'?"),
    ("[control]\nperiod = 0.003\n", "whole multiple of time.dt"),
    ("[robots]\npositions = [[0.5, 1.5]]\n", "robots.positions[0] (robot 1) = (0.5, 1.5) lies outside the domain"),
    ("[[sources]]\nposition = [2.0, 0.5]\n", "sources.0.position = (2.0, 0.5) lies outside the domain"),
    ("[[sources]]\nstrenght = 1.0\n", "did you mean 'sources.0.strength'?"),
    ("[[sources]]\nstrength = 1.0\n", "sources.0.position is required: [x, y]"),
    ("[boundary.x0]\ntype = 'neumann'\n", "boundary.x0.type = 'neumann' is not one of 'dirichlet', 'robin'"),
    ("[time]\nsubsteps = 1\n[grid]\nnx = 301\nny = 301\n", "time.substeps = 1 is unstable"),
    ("[[obstacles]]\nspeed = 0.3\n", "obstacles.0.waypoints needs at least one point"),
    ("[initial]\ntype = 'file'\n", "initial.type = 'file' needs initial.path"),
    ("[voronoi]\ncomm_radius = [1.0, 2.0]\n[robots]\npositions = [[0.1, 0.1], [0.2, 0.2], [0.3, 0.3]]\n",
     "voronoi.comm_radius has 2 values; give one, or one per robot (3)"),
    ("grid = 3\n", "grid must be a table"),
    ("[grid\n", "not valid TOML"),
])
def test_bad_config_messages(tmp_path, text, needle):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        config.load(p)
    assert needle in str(e.value)
    assert str(p) in str(e.value)  # the file is named


def test_unstable_substeps_message_gives_the_bound(tmp_path):
    p = tmp_path / "u.toml"
    p.write_text("[time]\nsubsteps = 1\n[grid]\nnx = 301\nny = 301\n")
    with pytest.raises(ConfigError) as e:
        config.load(p)
    # k dt_s (2/h^2) = 0.01 * 0.002 * 2 * 300^2 = 3.6 > 1/2; the automatic
    # choice is the smallest s with 3.6/s <= 0.45, i.e. 8
    assert "= 3.6 > 1/2" in str(e.value) and "the automatic 8" in str(e.value)


def test_overrides_are_typed_and_checked():
    sc = config.load(PAPER, ["grid.nx=61", "grid.ny=61", "control.mode=uniform", "sources.0.strength=0.5",
                             "robots.t_react=inf"])
    assert sc.grid.nx == 61 and sc.control.mode == "uniform" and sc.sources[0].strength == 0.5
    assert math.isinf(sc.robots.t_react)
    with pytest.raises(ConfigError, match="did you mean 'control.K_c'"):
        config.load(PAPER, ["control.Kc=1"])
    with pytest.raises(ConfigError, match="expected dotted.key=value"):
        config.load(PAPER, ["control.K_c"])
    with pytest.raises(ConfigError, match="there is no entry 3 in sources"):
        config.load(PAPER, ["sources.3.strength=1"])
    # one entry of a list of tables, replaced or appended, checked against its table
    sc = config.load(PAPER, ["sources.0={strength=2.0, position=[0.5, 0.5]}",
                             "sources.1={strength=1.0, position=[0.2, 0.3]}"])
    assert [s.strength for s in sc.sources] == [2.0, 1.0] and sc.sources[1].position == (0.2, 0.3)
    with pytest.raises(ConfigError, match=r"--set sources.0=\{strength=2.0\}: sources.0.position is required"):
        config.load(PAPER, ["sources.0={strength=2.0}"])  # a replaced table keeps nothing of the old one
    sc = config.load(PAPER, ["robots.positions.0=[0.1, 0.2]"])  # an entry of a plain list too
    assert sc.robot_positions[0] == (0.1, 0.2) and sc.n_robots == 4
    with pytest.raises(ConfigError, match=r"robots.positions.0 must have 2 entries, got 1"):
        config.load(PAPER, ["robots.positions.0=[0.1]"])
    with pytest.raises(ConfigError, match=r"--set sources.0=\{x=0.5\}: unknown key 'sources.0.x'"):
        config.load(PAPER, ["sources.0={x=0.5}"])
    with pytest.raises(ConfigError, match="no entry 3 in sources .it has 1; the next one is added as sources.1"):
        config.load(PAPER, ["sources.3={strength=1.0}"])
    # lengths of the grid and the run must be finite (they size arrays and step counts)
    for item in ("time.T=inf", "grid.Lx=inf", "time.dt=nan"):
        with pytest.raises(ConfigError, match="must be finite and > 0"):
            config.load(PAPER, [item])
    # a wrong type given with --set names the --set, not the file
    with pytest.raises(ConfigError, match=r"--set grid.nx=abc: grid.nx must be an integer, got 'abc'"):
        config.load(PAPER, ["grid.nx=abc"])


def test_substeps_chosen_by_the_spec_bound():
    # docs/model.md §2: smallest s with k (dt/s) (1/hx^2 + 1/hy^2) <= 0.45
    sc = config.load(PAPER, ["grid.nx=121", "grid.ny=61"])
    lam = 0.01 * 0.002 * (120 ** 2 + 60 ** 2)
    assert sc.substeps == math.ceil(lam / 0.45)
    assert 0.01 * 0.002 / sc.substeps * (120 ** 2 + 60 ** 2) <= 0.45


def test_cli_check_and_errors(tmp_path):
    exe = [sys.executable, "-m", "taichi_mas.cli"]
    ok = subprocess.run(exe + ["check", PAPER], capture_output=True, text=True)
    assert ok.returncode == 0 and "ok" in ok.stdout and "1 substep(s)" in ok.stdout
    bad = subprocess.run(exe + ["check", PAPER, "--set", "robots.k_pp=1"], capture_output=True, text=True)
    assert bad.returncode == 2
    assert "did you mean 'robots.k_p'" in bad.stderr and "Traceback" not in bad.stderr


def test_cli_check_reads_the_sweep_table_and_run_says_it_ignores_it(tmp_path):
    exe = [sys.executable, "-m", "taichi_mas.cli"]
    spec = Path("configs/sweep_showcase.toml")
    ok = subprocess.run(exe + ["check", str(spec)], capture_output=True, text=True)
    assert ok.returncode == 0 and "[sweep] ok — 96 members" in ok.stdout
    bad = tmp_path / "typo.toml"
    bad.write_text(spec.read_text().replace('"control.K_c"', '"control.Kc"'))
    r = subprocess.run(exe + ["check", str(bad)], capture_output=True, text=True)
    assert r.returncode == 2 and "did you mean 'control.K_c'" in r.stderr and "ok" not in r.stdout
    r = subprocess.run(exe + ["run", str(spec), "--set", "time.T=0.01", "--no-render", "--quiet",
                              "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 0 and "ignores: running its base scenario only" in r.stderr


def test_bad_ti_arch_fails_every_init_not_only_the_first(monkeypatch):
    from taichi_mas import runtime

    monkeypatch.setenv("TI_ARCH", "gpuu")
    for _ in range(2):
        with pytest.raises(runtime.ArchError, match="TI_ARCH='gpuu'"):
            runtime.arch_choice(pop=True)
    monkeypatch.setenv("TI_ARCH", "x64")
    assert runtime.arch_choice(pop=True) == "cpu" and "TI_ARCH" not in __import__("os").environ


@pytest.mark.parametrize("cmd", ["check", "run"])
def test_bad_ti_arch_is_named_without_a_traceback(tmp_path, cmd):
    import os

    env = dict(os.environ, TI_ARCH="gpuu")
    args = [sys.executable, "-m", "taichi_mas.cli", cmd, PAPER]
    if cmd == "run":
        args += ["--set", "time.T=0.01", "--no-render", "--quiet", "--out", str(tmp_path)]
    r = subprocess.run(args, capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "TI_ARCH='gpuu' is not one of cpu, gpu, cuda, vulkan; unset TI_ARCH" in r.stderr


def _kernel_with_a_typo():
    import taichi as ti

    f = ti.field(ti.f64, shape=4)

    @ti.kernel
    def typo():
        for i in f:
            f[i] = undefined_name + 1.0  # noqa: F821

    return typo


def test_kernel_compile_errors_still_name_file_line_and_source():
    import inspect

    # runtime._plain_source_positions drops Taichi's caret hints to save
    # compile time; the error a kernel author sees must still locate the code
    with pytest.raises(Exception) as e:
        _kernel_with_a_typo()()
    msg = str(e.value)
    src, first = inspect.getsourcelines(_kernel_with_a_typo)
    line = first + next(k for k, t in enumerate(src) if "undefined_name" in t)
    assert f'{__file__}", line {line}, in typo' in msg
    assert "f[i] = undefined_name + 1.0" in msg and "undefined_name" in msg.splitlines()[-1]


@pytest.mark.parametrize("item, says", [
    ("grid.nx=-5", "grid.nx = -5 must be >= 3"),
    ("robots.positions.2=[1.5, 0.5]", "robots.positions[2] (robot 3) = (1.5, 0.5) lies outside the domain"),
    ("robots.positions=[[0.2, 0.2], [2.0, 0.2]]", "robots.positions[1] (robot 2) = (2.0, 0.2) lies outside"),
    ("control.mode=cvtt", "control.mode = 'cvtt' is not one of"),
    ("time.substeps=1 --set grid.nx=301", "time.substeps = 1 is unstable"),
    ("grid.Lx=0.5", "sources.0.position = (0.75, 0.35) lies outside the domain [0, 0.5]"),
])
def test_range_errors_name_the_set_that_caused_them(item, says):
    items = item.split(" --set ")
    with pytest.raises(ConfigError) as e:
        config.load(PAPER, items)
    msg = str(e.value)
    assert msg.startswith(f"{PAPER} --set {items[-1] if 'substeps' in item else items[0]}: "), msg
    assert says in msg


def test_range_error_of_the_file_itself_names_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(Path(PAPER).read_text().replace("nx = 31", "nx = 2", 1))
    with pytest.raises(ConfigError, match=rf"^{bad}: grid.nx = 2 must be >= 3"):
        config.load(bad, ["control.K_c=0.1"])  # an unrelated --set is not blamed


@pytest.mark.parametrize("items, blamed", [
    (["voronoi.comm_radius=[1, 2]", "robots.k_p=2"], "voronoi.comm_radius=[1, 2]"),  # not robots.k_p
    (["sources.0.t_off=0.0", "sources.0.strength=1"], "sources.0.t_off=0.0"),
    (["sensors.layout=none", "robots.a_max=2"], "sensors.layout=none"),
])
def test_a_set_that_did_not_cause_the_error_is_not_blamed(items, blamed):
    with pytest.raises(ConfigError) as e:
        config.load(PAPER, items)
    where = str(e.value).split(": ", 1)[0]
    assert where == (f"{PAPER} --set {blamed}" if blamed else PAPER), str(e.value)


@pytest.mark.parametrize("item, says", [
    ("sources.3.strength=1", "there is no entry 3 in sources (it has one: sources.0)"),
    ("obstacles.5.speed=1", "there is no entry 5 in obstacles (it has one: obstacles.0)"),
])
def test_set_of_a_missing_entry_says_how_many_there_are(item, says):
    with pytest.raises(ConfigError) as e:
        config.load(PAPER, [item])
    assert says in str(e.value)


@pytest.mark.parametrize("sets,needle", [
    (["initial.path=\"nope.npy\""], "initial.path = 'nope.npy' has no effect: it is read when initial.type = 'file'"),
    (["initial.sigma=0.1"], "initial.sigma has no effect: it shapes initial.type = 'gaussian'"),
    (["sources.0.profile=\"constant\"", "sources.0.decay=3.0"], "sources.0.decay has no effect: it is the rate of profile = 'exp'"),
])
def test_a_key_without_effect_is_a_warning(sets, needle):
    with pytest.warns(config.ConfigWarning, match=needle.replace("(", r"\(").replace(")", r"\)")):
        config.load("configs/paper_icma05.toml", sets)


def test_a_key_with_effect_is_no_warning():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", config.ConfigWarning)
        config.load("configs/paper_icma05.toml", ["initial.type=\"gaussian\"", "initial.sigma=0.1"])
        config.load("configs/paper_icma05.toml")
