"""The sweep spec: a base config plus a [sweep] table, expanded into members
(product x zip x replicates), every key checked before any run."""

from __future__ import annotations

import difflib
import itertools
import json
import math
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import config as cfg
from ..config import ConfigError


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
    "t_safe_90": "time to 90 % safe again after the lowest point [s] (0: never below 90 %)",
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

    def where(self, source: str) -> str:
        """How a message names this member: the spec, its id and its values."""
        return f"{source} member {self.id} ({', '.join(f'{k}={_literal(v)}' for k, v in self.values.items())})"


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
    return expand(cfg.read_toml(path, "the sweep spec"), overrides, source=str(Path(path)))


def expand(data: dict, overrides=(), source: str = "<dict>") -> Plan:
    """The members of a spec given as a dict (the parsed TOML). A --set of a
    sweep.* key changes the sweep table itself (checked like the file's);
    every other --set changes the base scenario of every member."""
    data = cfg._deepcopy(data)
    sweep_sets = [o for o in overrides if o.split("=", 1)[0].strip().split(".")[0] == "sweep"]
    overrides = [o for o in overrides if o not in sweep_sets]
    for item in sweep_sets:
        cfg.apply_override(data, item, f"{source} --set {item}")
    sweep = data.pop("sweep", None)
    try:
        if not sweep:
            raise ConfigError(f"{source}: no [sweep] table; add one, e.g. "
                              "[sweep] product = { \"control.K_c\" = [0.1, 0.5] }")
        if not isinstance(sweep, dict):
            raise ConfigError(f"{source}: sweep must be a table ([sweep])")
        for k in sweep:
            if k not in SWEEP_ENTRIES:
                near = difflib.get_close_matches(k, SWEEP_ENTRIES, n=1, cutoff=0.5)
                hint = f"; did you mean 'sweep.{near[0]}'?" if near else ""
                raise ConfigError(f"{source}: unknown key 'sweep.{k}'{hint} (valid: {', '.join(SWEEP_ENTRIES)})",
                                  key=f"sweep.{k}")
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
    except ConfigError as e:  # name the --set that gave a sweep key at fault, as config.load does
        msg, item = str(e), next((o for o in reversed(sweep_sets) if o.split("=", 1)[0].strip() in str(e)
                                  or o.split("=", 1)[0].strip().rsplit(".", 1)[0] + " " in str(e)), None)
        if item is None or not msg.startswith(source + ": "):
            raise
        raise ConfigError(f"{source} --set {item}: {msg[len(source) + 2:]}", key=e.keys) from None

    keys = tuple(k for ks, _ in axes for k in ks)
    points = list(itertools.product(*(pts for _, pts in axes)))
    width = max(5, len(str(len(points) - 1)))
    name = str(base.get("name", "scenario"))
    members = []
    for index, combo in enumerate(points):
        values = dict(zip(keys, (v for pt in combo for v in pt)))
        mid = f"m{index:0{width}d}"
        d = cfg._deepcopy(base)
        where = Member(index, mid, values, None).where(source)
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
