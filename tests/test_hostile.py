"""Every key of the schema, set to hostile values: a clean refusal or a clean
acceptance, never a traceback, and never a hang (what `taichi-mas check` does,
in process: load, validate, budget)."""

import typing
from dataclasses import fields, is_dataclass

import pytest

from taichi_mas import config
from taichi_mas.cli import check
from taichi_mas.config import ConfigError
from taichi_mas.layouts import robot_positions

PAPER = "configs/paper_icma05.toml"
HOSTILE = ["-1", "0", "1e308", "-1e308", "nan", "inf", "-inf", '"x"', "[]", "true", "[1, 2, 3]", "1e-320", "{}",
           "[1e308, 1e308]", "[nan, 0.5]", "2147483648", "1e9"]


def schema_keys(cls=config.Scenario, prefix=""):
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        if f.name in config.TOP_LEVEL_NOT_KEYS:
            continue
        typ = hints[f.name]
        inner = config._tuple_of_dataclass(typ)
        if is_dataclass(typ):
            yield from schema_keys(typ, f"{prefix}{f.name}.")
        elif inner is not None:  # sources, obstacles: the paper config has one entry of each
            yield f"{prefix}{f.name}"
            yield from schema_keys(inner, f"{prefix}{f.name}.0.")
        else:
            yield f"{prefix}{f.name}"


KEYS = list(schema_keys())
STRUCTURAL = [["grid.nx=100000", "grid.ny=100000"], ["robots.layout=grid", "robots.count=1000000000"],
              ["sensors.nx=100000", "sensors.ny=100000"], ["robots.layout=random", "robots.count=2147483647"],
              ["time.dt=1e-300"], ["time.T=1e300", "time.dt=1e-300"], ["render.width=100000000"],
              ["sensors.layout=nodes", "sensors.stride=1", "grid.nx=60000", "grid.ny=60000"],
              ["voronoi.model=gabriel", "voronoi.max_overlap=2000000000"], ["voronoi.comm_radius=[1, 2]"],
              ["robots.layout=grid", "robots.count=4", "grid.Lx=1e300"],
              ["robots.layout=grid", "robots.count=4", "grid.Ly=1e300"]]


def test_schema_walk_covers_every_key():
    assert len(KEYS) > 80 and "sources.0.strength" in KEYS and "render.snapshots" in KEYS


@pytest.mark.parametrize("key", KEYS)
def test_hostile_values_are_refused_or_accepted_cleanly(key):
    for v in HOSTILE:
        _check_cleanly([f"{key}={v}"])


@pytest.mark.parametrize("items", STRUCTURAL, ids=[" ".join(x) for x in STRUCTURAL])
def test_structural_extremes_are_refused_or_accepted_cleanly(items):
    _check_cleanly(items)


def _check_cleanly(items):
    try:
        out = check(PAPER, items)
    except ConfigError as e:
        msg = str(e)
        assert "\n" not in msg and len(msg) < 600, msg
        return
    assert out.startswith(f"{PAPER}: ok"), out
    # what a run builds first, from an accepted config: the robots' start
    robot_positions(config.load(PAPER, items))
