"""A wheel installed outside the checkout runs the paper and any shipped config."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The project built as a wheel and installed into a fresh folder (its
    dependencies come from this environment); returns (env, cwd) to run it."""
    tmp = tmp_path_factory.mktemp("wheel")
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
                            "-w", str(tmp / "dist"), str(ROOT)], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr[-2000:]
    wheel = next((tmp / "dist").glob("taichi_mas-*.whl"))
    site = tmp / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
                   check=True, capture_output=True)
    cwd = tmp / "elsewhere"
    cwd.mkdir()
    env = dict(os.environ, PYTHONPATH=str(site), MPLBACKEND="Agg")
    return env, cwd, site


def run(installed, *args):
    env, cwd, _ = installed
    return subprocess.run([sys.executable, "-m", "taichi_mas.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def test_the_wheel_is_what_runs(installed):
    env, cwd, site = installed
    r = subprocess.run([sys.executable, "-c", "import taichi_mas, taichi_mas.configs as c; "
                        "print(taichi_mas.__file__); print(sorted(p.name for p in c.DIR.glob('*.toml')))"],
                       cwd=cwd, env=env, capture_output=True, text=True, check=True)
    where, names = r.stdout.splitlines()[-2:]
    assert where.startswith(str(site)), where
    assert "paper_icma05.toml" in names and "large_4096.toml" in names


def test_paper_runs_from_the_wheel(installed):
    r = run(installed, "paper", "--no-render", "--quiet", "--out", "paper")
    assert r.returncode == 0, r.stderr[-2000:]
    assert (installed[1] / "paper" / "report.md").is_file()


def test_a_shipped_config_runs_from_the_wheel(installed):
    _, _, site = installed
    config = site / "taichi_mas" / "configs" / "field_4096.toml"
    r = run(installed, "run", str(config), "--set", "grid.nx=64", "--set", "grid.ny=64", "--quiet", "--out", "f")
    assert r.returncode == 0, r.stderr[-2000:]
    assert (installed[1] / "f" / "series.csv").is_file()
