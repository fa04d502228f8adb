"""The budget: what `check` prints and `run` refuses on, against what a run really allocates."""

import subprocess
import sys
import warnings

import numpy as np
import pytest
import taichi as ti

from taichi_mas import budget, config
from taichi_mas.budget import BudgetError, estimate
from taichi_mas.simulation import Simulation

PAPER = "configs/paper_icma05.toml"
FIELD = "configs/field_4096.toml"


def _bytes(f) -> int:
    """What field f holds: a struct field's members, a vector field's lanes."""
    if isinstance(f, ti.StructField):
        return sum(_bytes(m) for m in f.field_dict.values())
    if not isinstance(f, ti.Field):
        return 0
    lanes = f.n * f.m if isinstance(f, ti.MatrixField) else 1
    return (8 if f.dtype.to_string() in ("f64", "i64") else 4) * int(np.prod(f.shape)) * lanes


def field_bytes(*objs):
    return sum(_bytes(f) for o in objs for f in vars(o).values())


@pytest.mark.parametrize("engine", ["fused", "parallel", "gpu"])
@pytest.mark.parametrize("model", ["exact", "gabriel"])
def test_fields_part_is_what_the_simulation_allocates(engine, model):
    # the State's fields (the model's and the driver's scratch) counted from
    # what Taichi allocated, against the budget's count from the specs
    sc = config.load(PAPER, [f"voronoi.model={model}", "robots.layout=random", "robots.count=9"])
    sim = Simulation(sc, engine)
    assert set(sim.st.spec) <= set(vars(sim.st))
    assert estimate(sc, "f64", render=False, engine=engine).parts["fields"] == field_bytes(sim.st)


@pytest.mark.parametrize("sets", [["voronoi.model=gabriel", "robots.layout=random", "robots.count=9"],
                                  ["robots.layout=grid", "robots.count=100"]])
def test_gpu_driver_part_is_what_the_driver_allocates(sets):
    from taichi_mas.drivers import gpu

    sc = config.load(PAPER, sets + ["time.T=0.002"])
    sim = Simulation(sc, engine_name="gpu")
    sim.advance(1)
    gf = gpu.fields_for(sim.st)
    objs = [gf, gf.cells] + [p for p in (gf.actuators, gf.sources) if p is not None]
    objs += [p.so for p in (gf.actuators, gf.sources) if p is not None]
    assert estimate(sc, "f64", render=False, engine="gpu").parts["GPU driver's sorts"] == field_bytes(*objs)


def test_checkpoint_part_covers_what_a_save_holds(tmp_path):
    # a save's peak of NumPy memory (tracemalloc sees numpy's buffers): the
    # copies of the fields and their pickled bytes, both at once
    import tracemalloc

    from taichi_mas import checkpoint

    sc = config.load(PAPER, ["grid.nx=257", "grid.ny=257", "time.T=0.02", "render.enabled=false"])
    sim = Simulation(sc)
    sim.advance(5)
    part = estimate(sc, "f64", render=False, checkpoint=True).parts["checkpoint save"]
    assert "checkpoint save" not in estimate(sc, "f64", render=False).parts
    never = config.load(PAPER, ["run.checkpoint_every=0"])
    assert "checkpoint save" not in estimate(never, "f64", render=False, checkpoint=True).parts
    tracemalloc.start()
    checkpoint.save(tmp_path / "c.pkl", sim, [], {"config_sha256": "x"})
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak <= part <= 3 * peak, (peak, part)


@pytest.mark.parametrize("model", ["exact", "gabriel"])
def test_tiles_part_is_what_the_binner_allocates(model):
    # the Lloyd step's grid, tiles and first lists, counted from the specs
    # the Binner allocates (a later update may replace the lists by longer
    # ones: the estimate is of a new run)
    from taichi_mas import binning

    sc = config.load(PAPER, ["sensors.nx=60", "sensors.ny=50", f"voronoi.model={model}", "robots.layout=random",
                             "robots.count=64", "time.T=0.002", "render.snapshots=[]", "run.engine=parallel"])
    sim = Simulation(sc)
    bn = binning.binner(sim.st)
    assert estimate(sc, "f64", render=False).parts["tiles"] == field_bytes(bn, bn.cs)


def test_rings_part_is_what_the_blocking_allocates():
    # the temporal blocking's rings, halos and splat table, counted from the
    # specs it allocates, with the strips of Taichi's thread count
    from taichi_mas import stencil

    sc = config.load(PAPER, ["grid.nx=1100", "grid.ny=1000", "sensors.nx=300", "sensors.ny=300",
                             "robots.layout=random", "robots.count=64", "time.T=0.002", "render.snapshots=[]"])
    sim = Simulation(sc)
    sim.advance(1)
    b = estimate(sc, "f64", render=False)
    assert sim.engine == "parallel" and sc.substeps > 1
    got_rings = field_bytes(stencil.blocking_for(sim.st))
    assert b.parts["blocking rings"] == got_rings


def test_a_run_that_cannot_fit_is_refused_with_need_limit_and_fix(monkeypatch):
    monkeypatch.setattr(budget, "available_memory", lambda: (2 ** 30, "this machine (available memory)"))
    sc = config.load(FIELD, ["grid.nx=16000", "grid.ny=16000", "time.T=1e-6", "render.snapshots=[]"])
    with pytest.raises(BudgetError) as e:
        Simulation(sc)  # before any field: the library refuses too, not only the command line
    msg = str(e.value)
    assert msg.startswith(f"{FIELD}: this run needs about ") and "fields 3.8" in msg
    assert "this machine (available memory) has 1 GiB" in msg and "coarser grid" in msg


def test_a_very_long_run_is_started_with_a_warning():
    from taichi_mas.cli import _budget

    sc = config.load(FIELD, ["grid.nx=4096", "grid.ny=4096", "time.T=1.0"])  # 1e6 steps of 16.8M nodes
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        _budget([[sc]], "f32", render=False)
    assert len(w) == 1 and "estimated to take about" in str(w[0].message) and "node-updates" in str(w[0].message)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        _budget([[config.load(PAPER)]], "f64", render=True)
    assert not w


def test_check_refuses_an_impossible_grid_fast():
    r = subprocess.run([sys.executable, "-m", "taichi_mas.cli", "check", PAPER, "--set", "grid.nx=100000",
                        "--set", "grid.ny=100000"], capture_output=True, text=True, timeout=5)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "the field alone needs 149 GiB of memory in f64" in r.stderr


def test_every_field_is_checked_against_32_bit_indices():
    # the grid check covers rho alone; a Gabriel membership table of
    # 5800^2 sensors x 64 cells holds 2.15e9 entries
    sc = config.load(PAPER, ["voronoi.model=gabriel", "voronoi.max_overlap=64", "robots.layout=grid",
                             "robots.count=64", "sensors.nx=5800", "sensors.ny=5800"])
    with pytest.raises(BudgetError, match=r"the field member would hold 2,152,960,000 elements .* voronoi.max_overlap"):
        estimate(sc, "f32")


def test_runs_in_one_process_keep_the_fields_of_every_shape():
    # the paper's four runs: cvt, uniform and uncontrolled share one shape,
    # the run without the obstacle has another, and both stay allocated
    from taichi_mas.budget import combine
    from taichi_mas.paper import variants

    bs = [estimate(v, "f64", render=False) for v in variants(config.load(PAPER)).values()]
    assert len({b.shape for b in bs}) == 2
    both = combine(bs)
    assert both.parts["fields"] == bs[0].parts["fields"] + bs[3].parts["fields"]
    assert both.parts["process"] == bs[0].parts["process"]  # once
