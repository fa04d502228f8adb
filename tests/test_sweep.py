"""Sweep specs: expansion, errors, batching, the table, and the Ray engine."""

import io
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from taichi_mas import metrics, sweep
from taichi_mas.config import ConfigError
from taichi_mas.simulation import Simulation

TINY = Path(__file__).parent / "data" / "sweep_tiny.toml"


def tiny(sweep_table=None, **tables):
    """The tiny spec as a dict, with its [sweep] table replaced if given."""
    d = tomllib.loads(TINY.read_text())
    if sweep_table is not None:
        d["sweep"] = sweep_table
    d.update(tables)
    return d


# --- expansion ------------------------------------------------------------------

def test_product_zip_replicates_expand_in_order():
    # product (last key fastest) x zip (element by element) x replicates
    # (innermost): 2 x 2 x 2 = 8 members, listed here by hand
    plan = sweep.expand(tiny({
        "product": {"control.K_c": [0.1, 0.2]},
        "zip": {"obstacles.0.speed": [0.2, 0.4], "robots.seed": [1, 2]},
        "replicates": {"key": "sensors.noise_seed", "count": 2},
    }))
    want = [(kc, sp, rs, ns) for kc in (0.1, 0.2) for sp, rs in ((0.2, 1), (0.4, 2)) for ns in (0, 1)]
    got = [(m.scenario.control.K_c, m.scenario.obstacles[0].speed, m.scenario.robots.seed,
            m.scenario.sensors.noise_seed) for m in plan.members]
    assert got == want
    assert plan.keys == ("control.K_c", "obstacles.0.speed", "robots.seed", "sensors.noise_seed")
    assert [m.id for m in plan.members] == [f"m{i:05d}" for i in range(8)]
    assert [tuple(m.values.values()) for m in plan.members] == want
    # everything not swept stays as in the base
    assert {m.scenario.robots.count for m in plan.members} == {2}
    assert plan.members[3].scenario.name == "tiny/m00003"


def test_nested_tables_equal_quoted_keys():
    quoted = sweep.expand(tiny({"product": {"control.K_c": [0.1, 0.2], "robots.count": [2, 3]}}))
    nested = sweep.expand(tiny({"product": {"control": {"K_c": [0.1, 0.2]}, "robots": {"count": [2, 3]}}}))
    assert [m.scenario for m in quoted.members] == [m.scenario for m in nested.members]
    assert [(m.scenario.control.K_c, m.scenario.robots.count) for m in quoted.members] == \
        [(0.1, 2), (0.1, 3), (0.2, 2), (0.2, 3)]


def test_overrides_apply_to_the_base_and_pairs_can_be_swept():
    plan = sweep.expand(tiny({"zip": {"sources.0.position": [[0.3, 0.3], [0.6, 0.7]]}}),
                        overrides=["control.K_c=0.25"])
    assert [m.scenario.sources[0].position for m in plan.members] == [(0.3, 0.3), (0.6, 0.7)]
    assert {m.scenario.control.K_c for m in plan.members} == {0.25}


@pytest.mark.parametrize("table, message", [
    ({"product": {"control.K_cc": [0.1]}}, "unknown key 'control.K_cc'; did you mean 'control.K_c'?"),
    ({"zip": {"obstacles.0.speed": [0.2, 0.3], "robots.seed": [1, 2, 3]}},
     "the lists of sweep.zip must have equal lengths: obstacles.0.speed has 2, robots.seed has 3"),
    ({"product": {"control.K_c": []}}, "sweep.product.control.K_c is an empty list; give at least one value"),
    ({"product": {"control.K_c": 0.1}}, "sweep.product.control.K_c must be a list of values"),
    ({"product": {"robots.positions": [[[0.1, 0.1]]]}}, "'robots.positions' is not a scalar key (a list)"),
    ({"product": {"obstacles.0": [1]}}, "'obstacles.0' is not a scalar key (a list of tables)"),
    ({"replicates": {"key": "avoidance", "count": 2}}, "'avoidance' is not a scalar key (a table)"),
    ({"product": {"obstacles.1.speed": [0.1]}},
     "'obstacles.1.speed': the base config has 1 [[obstacles]] entry; add entry 1 to the base config"),
    ({"prodcut": {"control.K_c": [0.1]}}, "unknown key 'sweep.prodcut'; did you mean 'sweep.product'?"),
    ({"product": {"control.K_c": [0.1]}, "zip": {"control.K_c": [0.2]}},
     "'control.K_c' is swept twice (sweep.product and sweep.zip)"),
    ({"replicates": {"key": "sensors.noise_seed"}}, "sweep.replicates must be { key = "),
    ({"figure": {"x": "robots.count"}}, "the [sweep] table sweeps nothing"),
    ({"product": {"control.K_c": [0.1]}, "figure": {"x": "robots.cont"}},
     "sweep.figure.x = 'robots.cont' is not a swept key"),
    # a value the schema rejects names the member and its values
    ({"product": {"robots.count": [2, 0]}},
     "member m00001 (robots.count=0): robots.layout = 'grid' needs robots.count >= 1"),
])
def test_bad_specs_say_what_to_change(table, message):
    with pytest.raises(ConfigError) as e:
        sweep.expand(tiny(table), source="spec.toml")
    assert message in str(e.value)
    assert str(e.value).startswith("spec.toml")


def test_a_config_without_a_sweep_table():
    d = tiny()
    del d["sweep"]
    with pytest.raises(ConfigError, match=r"no \[sweep\] table"):
        sweep.expand(d)


# --- batches --------------------------------------------------------------------

def test_batches_share_their_shape_and_have_one_size():
    plan = sweep.expand(tiny({"product": {"robots.count": [2, 3]}, "replicates": {"key": "robots.seed",
                                                                                  "count": 5}}))
    batches = sweep.make_batches(plan.members, max_batch=2)
    # 5 members of each count, at most 2 per batch: 3 batches of size 2 (the
    # last padded) per count
    assert [[m.scenario.n_robots for m in b.members] for b in batches] == \
        [[2, 2], [2, 2], [2], [3, 3], [3, 3], [3]]
    assert {b.size for b in batches} == {2}
    assert sorted(m.id for b in batches for m in b.members) == [m.id for m in plan.members]
    assert len(sweep.padded(batches[2])) == 2
    # min_batches spreads a group over workers
    assert [len(b.members) for b in sweep.make_batches(plan.members[:5], 256, min_batches=2)] == [3, 2]


def test_a_key_that_changes_the_shape_cannot_share_a_batch():
    plan = sweep.expand(tiny({"product": {"robots.count": [2, 3]}}))
    with pytest.raises(ConfigError, match="members of one batch must share the robot count"):
        Simulation([m.scenario for m in plan.members])
    assert sweep.batch_key(plan.members[0].scenario) != sweep.batch_key(plan.members[1].scenario)


def test_progress_shows_members_and_rate():
    buf = io.StringIO()
    p = sweep.SweepProgress(10, 2, enabled=True, stream=buf)
    p.add(4)
    p.show(p.done, final=True)
    assert "sweep 6/10 members (2 from before)" in buf.getvalue()
    assert "members/s" in buf.getvalue()
    quiet = io.StringIO()
    sweep.SweepProgress(10, 0, enabled=False, stream=quiet).add(3)
    assert quiet.getvalue() == ""


# --- the local engine -------------------------------------------------------------

@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    plan = sweep.load_spec(TINY)
    report = sweep.run_sweep(plan, out, series=True, quiet=True)
    return plan, out, report


def test_local_table_matches_single_runs(local_run):
    plan, out, report = local_run
    table = sweep.read_table(out / "sweep.csv")
    assert list(table[0]) == sweep.columns(plan)
    assert [r["member"] for r in table] == [m.id for m in plan.members]
    assert sorted(report["ran"]) == [m.id for m in plan.members] and report["failed"] == []
    # two shapes (2 and 3 robots), one batch each
    assert [(b["B"], b["first"], b["last"]) for b in report["batches"]] == \
        [(4, "m00000", "m00005"), (4, "m00002", "m00007")]
    for r, m in zip(table, plan.members):
        assert r["control.K_c"] == repr(m.scenario.control.K_c)
        assert r["robots.count"] == str(m.scenario.robots.count) == r["n_robots"]
        assert r["status"] == "ok"
    # the expected numbers: member m00007 run on its own (bitwise, test_batch.py)
    m = plan.members[7]
    rows = Simulation(m.scenario).run().series(0)
    want = sweep.metric_row(metrics.summarize(rows, m.scenario), m.scenario)
    assert {k: table[7][k] for k in want} == {k: sweep.cell_text(v) for k, v in want.items()}
    series = metrics.read_series(out / "members" / "m00007" / "series.csv")
    assert np.array_equal(series["sensor_sum"], rows[:, 2])
    assert (out / "sweep.png").stat().st_size > 10_000
    assert (out / "sweep.json").exists()


def test_resume_runs_only_missing_members(local_run, tmp_path):
    plan, out, _ = local_run
    full = (out / "sweep.csv").read_text()
    lines = full.splitlines(keepends=True)
    # a run stopped after the 2-robot batch, the last line torn mid-write
    kept = [lines[0]] + [ln for ln in lines[1:] if ln.split(",")[2] == "2"]
    (tmp_path / "sweep.csv").write_text("".join(kept) + lines[3][:17])
    report = sweep.run_sweep(plan, tmp_path, resume=True, quiet=True)
    assert report["ran"] == ["m00002", "m00003", "m00006", "m00007"]
    assert report["skipped"] == 4
    assert (tmp_path / "sweep.csv").read_text() == full
    again = sweep.run_sweep(plan, tmp_path, resume=True, quiet=True)
    assert again["ran"] == [] and again["batches"] == []
    assert (tmp_path / "sweep.csv").read_text() == full


def test_resume_refuses_another_spec(local_run, tmp_path):
    plan, out, _ = local_run
    (tmp_path / "sweep.csv").write_text((out / "sweep.csv").read_text())
    other = sweep.expand(tiny({"product": {"control.K_c": [0.2, 0.9], "robots.count": [2, 3]},
                               "replicates": {"key": "sensors.noise_seed", "values": [0, 1]}}))
    with pytest.raises(ConfigError, match="member m00004 does not match this sweep spec"):
        sweep.run_sweep(other, tmp_path, resume=True, quiet=True)


# --- the Ray engine ----------------------------------------------------------------

# one shape (2 robots), 4 members: two batches of 2 on two workers
RAY_SWEEP = {"product": {"control.K_c": [0.2, 0.8]}, "replicates": {"key": "sensors.noise_seed", "count": 2}}


@pytest.fixture(scope="module")
def ray_plan(tmp_path_factory):
    pytest.importorskip("ray")
    plan = sweep.expand(tiny(RAY_SWEEP))
    out = tmp_path_factory.mktemp("ray_local")
    sweep.run_sweep(plan, out, quiet=True)
    return plan, (out / "sweep.csv").read_text()


def test_ray_matches_local_and_retries_a_killed_worker(ray_plan, tmp_path, monkeypatch):
    plan, local = ray_plan
    marker = tmp_path / "crashed"
    monkeypatch.setenv(sweep.CRASH_ENV, "m00003")
    monkeypatch.setenv(sweep.CRASH_MARKER_ENV, str(marker))
    report = sweep.run_sweep(plan, tmp_path / "out", engine="ray", workers=2, quiet=True)
    assert marker.exists()  # the worker holding m00003 died once ...
    assert report["failed"] == []  # ... and its batch was retried
    assert len(report["batches"]) == 2
    assert (tmp_path / "out" / "sweep.csv").read_text() == local


@pytest.mark.slow  # 13 s; test_ray_matches_local_and_retries_a_killed_worker runs Ray by default
def test_ray_lost_batch_keeps_other_rows_and_resume_runs_only_it(ray_plan, tmp_path, monkeypatch):
    plan, local = ray_plan
    monkeypatch.setenv(sweep.CRASH_ENV, "m00003")  # no marker: it dies on the retry too
    with pytest.raises(sweep.SweepError, match=r"1 batch\(es\) failed \(2 members\)"):
        sweep.run_sweep(plan, tmp_path, engine="ray", workers=2, quiet=True)
    assert [r["member"] for r in sweep.read_table(tmp_path / "sweep.csv")] == ["m00000", "m00001"]
    monkeypatch.delenv(sweep.CRASH_ENV)
    report = sweep.run_sweep(plan, tmp_path, engine="ray", workers=2, resume=True, quiet=True)
    assert sorted(report["ran"]) == ["m00002", "m00003"]
    assert (tmp_path / "sweep.csv").read_text() == local


@pytest.mark.parametrize("sweep_key,values,words", [
    ("run.engine", '["auto", "fused"]', r"member m\d+ \(.*run\.engine=\"fused\".*\): run.engine = 'fused' .*cannot stop mid-step"),
    ("control.controller", '["taichi_mas.laws:CVT", "no_such_module:Law"]', r"member m\d+ \(.*no_such_module.*importing no_such_module raised ModuleNotFoundError"),
])
def test_check_and_sweep_refuse_a_member_that_a_run_would_refuse(tmp_path, sweep_key, values, words):
    # what only a run's start refuses (the driver's refusals, loading the
    # controller) is refused for every member before any batch runs, naming it
    text = TINY.read_text().replace('product = { "control.K_c" = [0.2, 0.8], "robots.count" = [2, 3] }',
                                    f'product = {{ "control.K_c" = [0.2, 0.8], "{sweep_key}" = {values} }}')
    text = text.replace('figure = { x = "robots.count", hue = "control.K_c" }', '')
    if sweep_key == "run.engine":
        text = text.replace("[control]\n", '[control]\ncontroller = "taichi_mas.laws:CVT"\n')
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    from taichi_mas.cli import check

    with pytest.raises(ConfigError, match=words):
        check(str(spec))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "taichi_mas.cli", "sweep", str(spec), "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr and re.search(words, r.stderr), r.stderr
    assert not out.exists()


def test_a_set_of_a_sweep_key_is_checked_and_takes_effect():
    # --set sweep.* changes the sweep table itself, checked like the file's own
    spec = "configs/sweep_showcase.toml"
    assert len(sweep.load_spec(spec).members) == 96  # 3 gains x 4 robot counts x 8 seeds
    plan = sweep.load_spec(spec, ["sweep.replicates.count=2", "time.T=0.1"])
    assert len(plan.members) == 24 and {m.values["sensors.noise_seed"] for m in plan.members} == {0, 1}
    assert all(m.scenario.time.T == 0.1 for m in plan.members)
    with pytest.raises(ConfigError, match=r"sweep_showcase.toml --set sweep.foo=2: unknown key 'sweep.foo'"):
        sweep.load_spec(spec, ["sweep.foo=2"])
    with pytest.raises(ConfigError, match=r"--set sweep.replicates.count=0: sweep.replicates.count = 0 must be"):
        sweep.load_spec(spec, ["sweep.replicates.count=0"])


def test_an_interrupted_sweep_keeps_its_rows_and_says_how_to_go_on(tmp_path, monkeypatch):
    from taichi_mas.sweep import command

    real = command.local

    def stopped(batches, *args):  # the first batch, then Ctrl-C
        stream = real(batches, *args)
        yield next(stream)
        raise KeyboardInterrupt

    monkeypatch.setattr(command, "local", stopped)
    plan = sweep.load_spec(TINY)
    with pytest.raises(KeyboardInterrupt) as e:
        sweep.run_sweep(plan, tmp_path, batch=2, quiet=True)
    kept = sweep.read_table(tmp_path / "sweep.csv")
    assert 0 < len(kept) < len(plan.members)
    assert (f"{len(kept)} of {len(plan.members)} members are in {tmp_path / 'sweep.csv'}; go on with: "
            f"taichi-mas sweep {plan.source} --out {tmp_path.resolve()} --resume") in str(e.value)
