"""Sweeps: one base config, many members, run in batches (locally or on Ray).

A sweep spec is an ordinary scenario config plus a ``[sweep]`` table::

    [sweep]
    product = { "control.K_c" = [0.02, 0.05, 0.1], "robots.count" = [4, 8, 16] }
    zip = { "obstacles.0.speed" = [0.2, 0.3], "robots.seed" = [1, 2] }
    replicates = { key = "sensors.noise_seed", values = [0, 1, 2] }   # or count = 3: 0, 1, 2
    figure = { x = "robots.count", hue = "control.K_c", y = ["final_over_peak", "t_safe_90"] }

- ``product``: every combination of the lists (the last key varies fastest);
- ``zip``: lists of equal length, taken element by element (one axis);
- ``replicates``: one key (usually a seed) and its values, the innermost axis.

The members are product x zip x replicates, in that order (3 x 3 x 2 x 3 = 54
above), numbered ``m00000``, ``m00001``, ...; each is the base config with its
values applied as ``--set key=value`` overrides (:func:`config.apply_override`),
after the command's own ``--set``, and validated (:func:`config.from_dict`).
Keys may be written quoted (``"control.K_c" = [...]``) or as nested tables
(``[sweep.product.control] K_c = [...]``). Only scalar keys can be swept
(numbers, strings, booleans, and fixed pairs such as ``sources.0.position``);
an indexed key (``obstacles.0.speed``) needs that entry in the base config.

Members that share everything that fixes the fields' sizes (the keys of
:func:`simulation.batch_shape`) are grouped; a group runs as batches of at
most ``--batch`` members (fewer when a member's rows would not fit
``ROWS_BUDGET_BYTES``), all of one size so that a group compiles its kernels
once (a short batch is padded with copies of its last member, whose results
are dropped). A member's numbers do not depend on its batch: batched and
single runs agree bitwise (tests/test_batch.py).

Output in DIR: ``sweep.csv`` (one row per member: id, swept values, status,
summary metrics; rows are appended as batches finish and sorted by member
at the end), ``sweep.json`` (engine, timings, batches), with ``--series``
``members/<id>/series.csv`` and ``config.json``, and ``sweep.png`` when the
spec has a ``figure``. ``--resume`` keeps the rows already in sweep.csv and
runs only the missing members. Engines: ``local`` (this process) and ``ray``
(one Ray task per batch, retried once if its worker dies; a local Ray
instance with ``--workers`` CPUs, or the cluster at ``--address``).
"""

from __future__ import annotations

import csv
import difflib
import itertools
import json
import logging
import math
import os
import sys
import time
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from . import config as cfg
from .config import ConfigError

log = logging.getLogger("taichi_mas")

SWEEP_ENTRIES = ("product", "zip", "replicates", "figure")

# A batch keeps every row of every member in memory (Simulation.rows, plus a
# copy while a member's series is cut out); this caps a batch's share.
ROWS_BUDGET_BYTES = 768 * 2 ** 20

METRICS = (
    "n_robots", "peak_sensor_sum", "t_peak", "final_sensor_sum", "final_over_peak",
    "monotone_after_peak", "max_rise_after_peak", "final_mass", "final_safe_fraction",
    "safe_fraction_at_1", "safe_fraction_at_2", "safe_fraction_at_3", "safe_fraction_at_4",
    "safe_fraction_at_5", "min_safe_fraction", "t_min_safe", "t_safe_90", "min_obstacle_distance", "unavoidable_collision_steps",
    "max_overlap_fraction",
)
LABELS = {
    "final_over_peak": "final / peak sum of readings",
    "t_safe_90": "time to 90 % safe again [s]",
    "robots.count": "robots",
    "control.K_c": "K_c",
}

# Test hooks for the Ray engine's fault tolerance: a worker whose batch holds
# member CRASH_ENV exits abruptly (as if killed), once if CRASH_MARKER_ENV names
# a file (created at the crash), on every attempt otherwise.
CRASH_ENV = "TAICHI_MAS_SWEEP_CRASH"
CRASH_MARKER_ENV = "TAICHI_MAS_SWEEP_CRASH_MARKER"


class SweepError(RuntimeError):
    """Some batches failed; the rows of the others are written."""


@dataclass(frozen=True)
class Member:
    index: int
    id: str
    values: dict  # swept key -> value, in column order
    scenario: cfg.Scenario


@dataclass(frozen=True)
class Plan:
    source: str
    name: str
    keys: tuple[str, ...]  # swept keys in column order
    members: tuple[Member, ...]
    figure: dict | None


# --- the spec -----------------------------------------------------------------

def load_spec(path: str | Path, overrides=()) -> Plan:
    """Read a sweep spec (TOML), apply ``--set`` overrides to its base, expand."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the sweep spec ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    return expand(data, overrides, source=str(path))


def expand(data: dict, overrides=(), source: str = "<dict>") -> Plan:
    """The members of a spec given as a dict (the parsed TOML)."""
    data = dict(data)
    sweep = data.pop("sweep", None)
    if not sweep:
        raise ConfigError(f"{source}: no [sweep] table; add one, e.g. "
                          "[sweep] product = { \"control.K_c\" = [0.1, 0.5] }")
    if not isinstance(sweep, dict):
        raise ConfigError(f"{source}: sweep must be a table ([sweep])")
    for k in sweep:
        if k not in SWEEP_ENTRIES:
            near = difflib.get_close_matches(k, SWEEP_ENTRIES, n=1, cutoff=0.5)
            hint = f"; did you mean 'sweep.{near[0]}'?" if near else ""
            raise ConfigError(f"{source}: unknown key 'sweep.{k}'{hint} (valid: {', '.join(SWEEP_ENTRIES)})")
    base = cfg._deepcopy(data)
    for item in overrides:
        cfg.apply_override(base, item, f"{source} --set {item}")

    axes: list[tuple[list[str], list[tuple]]] = []  # (keys, one tuple of values per point)
    seen: dict[str, str] = {}

    def claim(key, where):
        if key in seen:
            raise ConfigError(f"{source}: {key!r} is swept twice (sweep.{seen[key]} and sweep.{where}); "
                              "keep it in one place")
        seen[key] = where
        _check_key(key, base, f"{source}: sweep.{where}")

    product = _flatten(sweep.get("product", {}), "product", source)
    for key, vals in product.items():
        claim(key, "product")
        axes.append(([key], [(v,) for v in _values(vals, f"sweep.product.{key}", source)]))
    zipped = _flatten(sweep.get("zip", {}), "zip", source)
    if zipped:
        lists = {}
        for key, vals in zipped.items():
            claim(key, "zip")
            lists[key] = _values(vals, f"sweep.zip.{key}", source)
        lens = {k: len(v) for k, v in lists.items()}
        if len(set(lens.values())) > 1:
            raise ConfigError(f"{source}: the lists of sweep.zip must have equal lengths: "
                              + ", ".join(f"{k} has {n}" for k, n in lens.items()))
        keys = list(lists)
        axes.append((keys, list(zip(*lists.values()))))
    if "replicates" in sweep:
        rep = sweep["replicates"]
        if not isinstance(rep, dict) or "key" not in rep or ("values" in rep) == ("count" in rep):
            raise ConfigError(f"{source}: sweep.replicates must be {{ key = \"sensors.noise_seed\", "
                              "values = [0, 1, 2] }} or {{ key = ..., count = 3 }}")
        extra = set(rep) - {"key", "values", "count"}
        if extra:
            raise ConfigError(f"{source}: unknown key 'sweep.replicates.{sorted(extra)[0]}' "
                              "(valid: key, values, count)")
        key = rep["key"]
        if not isinstance(key, str):
            raise ConfigError(f"{source}: sweep.replicates.key must be a dotted key string, got {key!r}")
        claim(key, "replicates")
        if "count" in rep:
            n = rep["count"]
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise ConfigError(f"{source}: sweep.replicates.count = {n!r} must be an integer >= 1")
            vals = list(range(n))
        else:
            vals = _values(rep["values"], "sweep.replicates.values", source)
        axes.append(([key], [(v,) for v in vals]))
    if not axes:
        raise ConfigError(f"{source}: the [sweep] table sweeps nothing; give product, zip or replicates")

    keys = tuple(k for ks, _ in axes for k in ks)
    points = list(itertools.product(*(pts for _, pts in axes)))
    width = max(5, len(str(len(points) - 1)))
    name = str(base.get("name", "scenario"))
    members = []
    for index, combo in enumerate(points):
        values = dict(zip(keys, (v for pt in combo for v in pt)))
        mid = f"m{index:0{width}d}"
        d = cfg._deepcopy(base)
        label = ", ".join(f"{k}={_literal(v)}" for k, v in values.items())
        where = f"{source} member {mid} ({label})"
        try:
            for k, v in values.items():
                cfg.apply_override(d, f"{k}={_literal(v)}", where)
            d["name"] = f"{name}/{mid}"
            # source stays the spec's path: relative paths in the config resolve against it
            sc = cfg.from_dict(d, source=source)
        except ConfigError as e:
            msg = str(e)
            raise ConfigError(where + msg[len(source):] if msg.startswith(source + ":") else msg) from None
        members.append(Member(index, mid, values, sc))
    figure = _check_figure(sweep.get("figure"), keys, source)
    return Plan(source, name, keys, tuple(members), figure)


def _flatten(table, where: str, source: str, prefix: str = "") -> dict[str, Any]:
    """{"control": {"K_c": [..]}} and {"control.K_c": [..]} both -> {"control.K_c": [..]}."""
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: sweep.{where} must be a table of dotted.key = [values]")
    out = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, where, source, key + "."))
        else:
            out[key] = v
    return out


def _values(vals, key: str, source: str) -> list:
    if not isinstance(vals, list):
        raise ConfigError(f"{source}: {key} must be a list of values, e.g. [0.1, 0.2], got {vals!r}")
    if not vals:
        raise ConfigError(f"{source}: {key} is an empty list; give at least one value")
    return vals


def _check_key(key: str, base: dict, where: str) -> None:
    """The key exists in the schema, is a scalar (or fixed pair), and its list entries exist."""
    typ = cfg.schema_type(key, where)
    origin = typing.get_origin(typ)
    scalar = typ in (int, float, str, bool)
    pair = origin is tuple and typ.__args__[-1] is not Ellipsis and all(
        a in (int, float, str, bool) for a in typ.__args__)
    if not (scalar or pair):
        what = ("a table" if isinstance(typ, type) and hasattr(typ, "__dataclass_fields__")
                else "a list of tables" if cfg._tuple_of_dataclass(typ) else
                "a table" if typ is dict else "a list")
        raise ConfigError(f"{where}: {key!r} is not a scalar key ({what}); sweep one value at a time, "
                          "e.g. control.K_c, robots.count, obstacles.0.speed or a pair such as sources.0.position")
    node: Any = base
    parts = key.split(".")
    for i, p in enumerate(parts[:-1]):
        if p.isdigit():
            have = len(node) if isinstance(node, list) else 0
            if int(p) >= have:
                table = ".".join(parts[:i])
                raise ConfigError(f"{where}: {key!r}: the base config has {have} [[{table}]] "
                                  f"entr{'y' if have == 1 else 'ies'}; add entry {p} to the base config")
            node = node[int(p)]
        else:
            node = node.get(p, {}) if isinstance(node, dict) else {}


def _check_figure(fig, keys, source):
    if fig is None:
        return None
    if not isinstance(fig, dict):
        raise ConfigError(f"{source}: sweep.figure must be a table, e.g. {{ x = \"robots.count\" }}")
    extra = set(fig) - {"x", "hue", "y"}
    if extra:
        raise ConfigError(f"{source}: unknown key 'sweep.figure.{sorted(extra)[0]}' (valid: x, hue, y)")
    for k in ("x", "hue"):
        if k in fig and fig[k] not in keys:
            near = difflib.get_close_matches(str(fig[k]), keys, n=1, cutoff=0.5)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise ConfigError(f"{source}: sweep.figure.{k} = {fig[k]!r} is not a swept key{hint} "
                              f"(swept: {', '.join(keys)})")
    if "x" not in fig:
        raise ConfigError(f"{source}: sweep.figure needs x = one of the swept keys ({', '.join(keys)})")
    y = fig.get("y", ["final_over_peak", "t_safe_90"])
    y = [y] if isinstance(y, str) else y
    for m in y:
        if m not in METRICS:
            near = difflib.get_close_matches(str(m), METRICS, n=1, cutoff=0.5)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise ConfigError(f"{source}: sweep.figure.y: {m!r} is not a metric{hint} (metrics: {', '.join(METRICS)})")
    return {"x": fig["x"], "hue": fig.get("hue"), "y": list(y)}


def _literal(v) -> str:
    """A value as TOML, for apply_override."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_literal(x) for x in v) + "]"
    return str(v)


# --- batches ------------------------------------------------------------------

def batch_key(sc: cfg.Scenario) -> tuple:
    """What members of one batch must share: simulation.BATCH_RULE."""
    from .simulation import batch_key as key

    return key(sc)


def member_bytes(sc: cfg.Scenario) -> int:
    from .engine import n_columns

    return 2 * (sc.n_steps + 1) * n_columns(sc.n_robots) * 8


@dataclass(frozen=True)
class Batch:
    index: int
    members: tuple[Member, ...]
    size: int  # members simulated, padding included (one size per group: one compilation)


def make_batches(members, max_batch: int, min_batches: int = 1) -> list[Batch]:
    """Groups of equal batch_key, each cut into equal-size batches of at most
    max_batch members (and the memory cap), at least min_batches per group
    where it has that many members."""
    groups: dict[tuple, list[Member]] = {}
    for m in members:
        groups.setdefault(batch_key(m.scenario), []).append(m)
    out = []
    for ms in groups.values():
        cap = max(1, min(max_batch, ROWS_BUDGET_BYTES // member_bytes(ms[0].scenario)))
        n = max(math.ceil(len(ms) / cap), min(min_batches, len(ms)))
        size = math.ceil(len(ms) / n)
        chunks = [ms[i:i + size] for i in range(0, len(ms), size)]
        for c in chunks:
            out.append(Batch(len(out), tuple(c), size))
    return out


def run_batch(scenarios: list[cfg.Scenario], n_real: int, want_series: bool = False,
              on_progress=None) -> tuple[list[dict], dict]:
    """Simulate scenarios as one batch in this process's Taichi runtime.

    Returns the first n_real members' results ({"metrics", "status", and
    "rows" when want_series}) and the batch's timings.
    """
    from . import engine, metrics
    from .simulation import Simulation
    from .trackers import Tracker

    B = len(scenarios)
    sim = Simulation(scenarios)
    trackers = []
    if on_progress is not None:
        class _Report(Tracker):
            interval = max(1, sim.n_total // 20)

            def handle(self, s):
                on_progress(n_real * s.n / s.n_total)
        trackers.append(_Report())
    t0 = time.perf_counter()
    sim.run(trackers)
    total = time.perf_counter() - t0
    results = []
    for b in range(n_real):
        rows = sim.series(b)
        m = metrics.summarize(rows, scenarios[b])
        ok = bool(np.isfinite(rows[:, [engine.C_MASS, engine.C_SUM]]).all())
        r = {"status": "ok" if ok else "diverged", "metrics": _metric_row(m, scenarios[b])}
        if want_series:
            r["rows"] = rows
            r["n_robots"] = sim.shape.n_robots
            r["gabriel"] = sim.shape.gabriel
        results.append(r)
    from .runtime import current

    rt = current()
    info = {"B": B, "members": n_real, "engine": sim.engine, "chunk_steps": sim.chunk_steps,
            "steps": sim.n_total, "compile_time_s": sim.compile_time_s, "wall_time_s": sim.wall_time_s,
            "total_time_s": total, "arch": rt.arch, "device": rt.device, "pid": os.getpid()}
    return results, info


def _metric_row(m: dict, sc: cfg.Scenario) -> dict:
    out = {"n_robots": sc.n_robots}
    for k in ("peak_sensor_sum", "t_peak", "final_sensor_sum", "final_over_peak", "monotone_after_peak",
              "max_rise_after_peak", "final_mass", "final_safe_fraction"):
        out[k] = m[k]
    for s in range(1, 6):
        out[f"safe_fraction_at_{s}"] = m["safe_fraction_at"].get(str(s))
    out["min_safe_fraction"] = m.get("min_safe_fraction")
    out["t_min_safe"] = m.get("t_min_safe")
    out["t_safe_90"] = m["t_safe_90"]
    d = [x for x in m["min_obstacle_distance"] if x is not None]
    out["min_obstacle_distance"] = min(d) if d else None
    out["unavoidable_collision_steps"] = m["unavoidable_collision_steps"]
    out["max_overlap_fraction"] = m.get("max_overlap_fraction")
    return out


# --- engines: each yields (batch, results, info) or (batch, None, error) ---------

def _local(batches, want_series, arch, precision, seed, progress) -> Iterator[tuple]:
    from . import runtime
    from .simulation import SimulationError

    runtime.init(arch, precision, seed=seed)
    for bt in batches:
        scs = _padded(bt)
        done = progress.done
        try:
            res, info = run_batch(scs, len(bt.members), want_series,
                                  on_progress=lambda k, d=done: progress.show(d + k))
        except (SimulationError, ConfigError) as e:
            yield bt, None, str(e)
            continue
        yield bt, res, info


def _padded(bt: Batch) -> list[cfg.Scenario]:
    scs = [m.scenario for m in bt.members]
    return scs + [scs[-1]] * (bt.size - len(scs))


def _ray_task(scenarios, n_real, member_ids, want_series, arch, precision, seed):
    """One batch in a Ray worker; Taichi starts once per worker process."""
    crash = os.environ.get(CRASH_ENV)
    if crash and crash in member_ids:
        marker = os.environ.get(CRASH_MARKER_ENV)
        if not marker or not os.path.exists(marker):
            if marker:
                Path(marker).write_text(f"worker {os.getpid()} crashed on batch with {crash}\n")
            os._exit(1)
    if "TI_CPU_MAX_NUM_THREADS" not in os.environ:
        import ray

        n = ray.get_runtime_context().get_assigned_resources().get("CPU", 1)
        os.environ["TI_CPU_MAX_NUM_THREADS"] = str(max(1, int(n)))
    from . import runtime

    runtime.init(arch, precision, seed=seed)
    return run_batch(scenarios, n_real, want_series)


def _ray(batches, want_series, arch, precision, seed, address, workers, quiet) -> Iterator[tuple]:
    try:
        import ray
    except ImportError:
        raise ConfigError("--engine ray needs Ray: pip install 'taichi-mas[ray]' (or 'ray>=2.9'), "
                          "or use --engine local") from None
    started = False
    if not ray.is_initialized():
        kw = dict(include_dashboard=False, log_to_driver=not quiet,
                  logging_level=logging.WARNING if quiet else logging.INFO)
        fwd = {k: os.environ[k] for k in (CRASH_ENV, CRASH_MARKER_ENV) if k in os.environ}
        if fwd:
            kw["runtime_env"] = {"env_vars": fwd}
        if address:
            try:
                ray.init(address=address, **kw)
            except (ConnectionError, RuntimeError) as e:
                raise ConfigError(f"--address {address}: cannot connect to a Ray cluster there ({e}); check "
                                  "`ray status` on the head node, or drop --address to start a local "
                                  "instance") from None
        else:
            ray.init(num_cpus=workers, **kw)
        started = True
    try:
        gpu = (arch or os.environ.get("TI_ARCH") or "cpu") != "cpu"
        task = ray.remote(_ray_task).options(max_retries=1, retry_exceptions=False,
                                             num_cpus=0 if gpu else 1, num_gpus=1 if gpu else 0)
        pending = {}
        for bt in batches:
            ref = task.remote(_padded(bt), len(bt.members), [m.id for m in bt.members], want_series,
                              arch, precision, seed)
            pending[ref] = bt
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                bt = pending.pop(ref)
                try:
                    res, info = ray.get(ref)
                except ray.exceptions.RayError as e:
                    cause = getattr(e, "cause", None)  # a RayTaskError wraps the task's own exception
                    msg = f"{type(cause).__name__}: {cause}" if cause is not None else \
                        f"{type(e).__name__}: {str(e).strip().splitlines()[-1]}"
                    yield bt, None, msg
                    continue
                yield bt, res, info
    finally:
        if started:
            ray.shutdown()


# --- the table ------------------------------------------------------------------

def columns(plan: Plan) -> list[str]:
    return ["member", *plan.keys, "status", *METRICS]


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return repr(v) if math.isfinite(v) else ("" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (list, tuple)):
        return json.dumps(list(v))
    return str(v)


def _row(m: Member, res: dict) -> dict:
    r = {"member": m.id}
    r.update({k: _cell(v) for k, v in m.values.items()})
    r["status"] = res["status"]
    r.update({k: _cell(v) for k, v in res["metrics"].items()})
    return r


def read_table(path: str | Path) -> list[dict]:
    """sweep.csv as a list of {column: text} (complete rows only)."""
    with open(path, newline="") as f:
        rd = csv.reader(f)
        header = next(rd, None)
        if header is None:
            return []
        return [dict(zip(header, row)) for row in rd if len(row) == len(header)]


def _finished(plan: Plan, path: Path) -> dict[str, dict]:
    """Rows already in DIR/sweep.csv, checked against this plan."""
    with open(path, newline="") as f:
        header = next(csv.reader(f), None)
    if header != columns(plan):
        raise ConfigError(f"{path} was written by another sweep (its columns differ); "
                          "use another --out, or drop --resume to start again")
    by_id = {m.id: m for m in plan.members}
    kept = {}
    for row in read_table(path):
        m = by_id.get(row["member"])
        if m is None or any(row[k] != _cell(v) for k, v in m.values.items()):
            raise ConfigError(f"{path}: member {row['member']} does not match this sweep spec; "
                              "use another --out, or drop --resume to start again")
        kept[m.id] = row
    return kept


def _write_sorted(path: Path, plan: Plan, rows: dict[str, dict]) -> None:
    order = {m.id: m.index for m in plan.members}
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, columns(plan))
        w.writeheader()
        for mid in sorted(rows, key=order.__getitem__):
            w.writerow(rows[mid])
    os.replace(tmp, path)


# --- progress -------------------------------------------------------------------

class SweepProgress:
    """Members done / total and the rate, on stderr (off when quiet or in CI)."""

    def __init__(self, total: int, skipped: int, enabled: bool, stream=None):
        self.total, self.skipped = total, skipped
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = self.enabled and self.stream.isatty()
        self.done = 0  # members finished in this run
        self.t0 = time.perf_counter()
        self.last = 0.0

    def show(self, done: float, final: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not final and (now - self.last < (0.2 if self.tty else 5.0)):
            return
        self.last = now
        el = now - self.t0
        rate = done / el if el > 0 else 0.0
        todo = self.total - self.skipped
        left = (todo - done) / rate if rate > 0 else math.inf
        msg = (f"sweep {self.skipped + int(done)}/{self.total} members"
               + (f" ({self.skipped} from before)" if self.skipped else "")
               + f", {rate:.2f} members/s, {el:.1f} s elapsed" + (f", {left:.0f} s left" if math.isfinite(left)
                                                                   and not final else ""))
        self.stream.write(("\r" + msg + "  ") if self.tty else msg + "\n")
        if final and self.tty:
            self.stream.write("\n")
        self.stream.flush()

    def add(self, n: int) -> None:
        self.done += n
        self.show(self.done, final=False)


# --- the command --------------------------------------------------------------------

def run_sweep(plan: Plan, out: str | Path, engine: str = "local", address: str | None = None,
              workers: int = 2, resume: bool = False, series: bool = False, batch: int = 256,
              arch: str | None = None, precision: str = "f64", quiet: bool = False) -> dict:
    """Run every member not yet in DIR/sweep.csv; returns a report (also in sweep.json).

    Raises SweepError after writing the other rows when a batch failed.
    """
    if engine not in ("local", "ray"):
        raise ConfigError(f"--engine {engine!r} must be 'local' or 'ray'")
    if batch < 1:
        raise ConfigError(f"--batch {batch} must be >= 1")
    if workers < 1:
        raise ConfigError(f"--workers {workers} must be >= 1")
    if address and engine != "ray":
        raise ConfigError("--address names a Ray cluster; add --engine ray")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "sweep.csv"
    rows = _finished(plan, path) if resume and path.exists() else {}
    _write_sorted(path, plan, rows)  # a fresh header, or the kept rows without a torn last line
    todo = [m for m in plan.members if m.id not in rows]
    batches = make_batches(todo, batch, min_batches=workers if engine == "ray" else 1)
    progress = SweepProgress(len(plan.members), len(rows), enabled=not quiet and not os.environ.get("CI"))
    seed = plan.members[0].scenario.run.seed
    t0 = time.perf_counter()
    if not batches:
        stream = iter(())
    elif engine == "local":
        stream = _local(batches, series, arch, precision, seed, progress)
    else:
        stream = _ray(batches, series, arch, precision, seed, address, workers, quiet)
    infos, failed, ran = [], [], []
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, columns(plan))
        for bt, res, info in stream:
            if res is None:
                failed.append({"batch": bt.index, "members": [m.id for m in bt.members], "error": info})
                log.warning("sweep batch %d (%s..%s) failed: %s", bt.index, bt.members[0].id,
                            bt.members[-1].id, info)
                continue
            for m, r in zip(bt.members, res):
                if series:
                    _write_member(out / "members" / m.id, m, r)
                row = _row(m, r)
                rows[m.id] = row
                w.writerow(row)
                ran.append(m.id)
            f.flush()  # a finished batch survives whatever happens next
            infos.append({"batch": bt.index, "first": bt.members[0].id, "last": bt.members[-1].id, **info})
            progress.add(len(bt.members))
    wall = time.perf_counter() - t0
    progress.show(progress.done, final=True)
    _write_sorted(path, plan, rows)
    from . import metrics
    from .runtime import versions

    report = {
        "spec": plan.source, "name": plan.name, "keys": list(plan.keys), "members": len(plan.members),
        "ran": ran, "skipped": len(plan.members) - len(todo), "failed": failed, "engine": engine,
        "workers": workers if engine == "ray" else 1, "address": address, "precision": precision,
        "requested_arch": arch, "batches": infos, "wall_time_s": wall,
        "members_per_s": len(ran) / wall if wall > 0 else None, "csv": str(path), "versions": versions(),
    }
    if plan.figure and not failed and len(rows) == len(plan.members):
        report["figure"] = str(plot(out, **plan.figure, title=plan.name))
    metrics.write_json(out / "sweep.json", report)
    if failed:
        lost = sum(len(x["members"]) for x in failed)
        raise SweepError(f"{len(failed)} batch(es) failed ({lost} members), first: {failed[0]['error']}; "
                         f"the other {len(rows)} rows are in {path}; rerun with --resume to run only the rest")
    return report


def _write_member(d: Path, m: Member, r: dict) -> None:
    from . import metrics

    d.mkdir(parents=True, exist_ok=True)
    metrics.write_series(d / "series.csv", r["rows"], r["n_robots"], r["gabriel"])
    metrics.write_json(d / "config.json", cfg.to_dict(m.scenario))


# --- the figure -----------------------------------------------------------------------

def plot(out: str | Path, x: str, hue: str | None = None,
         y=("final_over_peak", "t_safe_90"), title: str | None = None) -> Path:
    """DIR/sweep.png: each metric in y against x, one line per hue value, the
    mean over all other members (replicates) with +-1 standard deviation."""
    from matplotlib.figure import Figure

    out = Path(out)
    table = read_table(out / "sweep.csv")
    y = [y] if isinstance(y, str) else list(y)
    num = lambda s: float(s) if s not in ("", None) else math.nan  # noqa: E731
    hues = sorted({r[hue] for r in table}, key=num) if hue else [None]
    xs = sorted({r[x] for r in table}, key=num)
    fig = Figure(figsize=(4.2 * len(y), 3.6), dpi=120, layout="constrained")
    axes = fig.subplots(1, len(y), squeeze=False)[0]
    for ax, metric in zip(axes, y):
        for h in hues:
            mean, sd, reached = [], [], []
            for xv in xs:
                v = np.array([num(r[metric]) for r in table if r[x] == xv and (h is None or r[hue] == h)])
                fin = v[np.isfinite(v)]
                mean.append(fin.mean() if len(fin) else math.nan)
                sd.append(fin.std() if len(fin) else math.nan)
                reached.append(f"{len(fin)}/{len(v)}")
            label = f"{LABELS.get(hue, hue)} = {h}" if hue else None
            ax.errorbar([num(v) for v in xs], mean, yerr=sd, marker="o", ms=4, capsize=3, label=label)
            for xv, m_, rc in zip(xs, mean, reached):
                n, tot = rc.split("/")
                if n != tot and math.isfinite(m_):  # some replicates never got there
                    ax.annotate(rc, (num(xv), m_), fontsize=6, textcoords="offset points", xytext=(3, 3))
        xv = [num(v) for v in xs]
        if all(v > 0 for v in xv) and max(xv) / min(xv) >= 4:
            ax.set_xscale("log", base=2)
            ax.set_xticks(xv, [f"{v:g}" for v in xv])
        ax.set_xlabel(LABELS.get(x, x))
        ax.set_ylabel(LABELS.get(metric, metric))
        ax.grid(alpha=0.3)
        if hue:
            ax.legend(fontsize=7)
    n_rep = len(table) // max(1, len(xs) * len(hues))
    fig.suptitle(f"{title or out.name}: mean +- sd over {n_rep} members per point", fontsize=9)
    path = out / "sweep.png"
    fig.savefig(path, metadata={"Software": None})  # no version stamp (see figures.py)
    return path


def main(args, plan: Plan | None = None) -> int:
    """`taichi-mas sweep SPEC --out DIR [...]` (argparse args from cli.py;
    plan: the spec already loaded)."""
    plan = plan or load_spec(args.spec, args.overrides)
    try:
        rep = run_sweep(plan, args.out, engine=args.engine, address=args.address, workers=args.workers,
                        resume=args.resume, series=args.series, batch=args.batch, arch=args.arch,
                        precision=args.precision, quiet=args.quiet)
    except SweepError as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    if not args.quiet:
        rate = f", {rep['members_per_s']:.2f} members/s" if rep["members_per_s"] else ""
        print(f"{plan.source}: {rep['members']} members ({len(rep['ran'])} run, {rep['skipped']} from before) "
              f"in {len(rep['batches'])} batch(es), {rep['wall_time_s']:.1f} s{rate}, engine {rep['engine']}")
        print(f"wrote {rep['csv']}" + (f", {rep['figure']}" if "figure" in rep else ""))
    return 0


__all__ = ["Plan", "Member", "Batch", "SweepError", "load_spec", "expand", "batch_key", "make_batches",
           "run_batch", "run_sweep", "read_table", "columns", "plot", "main", "METRICS"]
