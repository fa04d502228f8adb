"""Scenario parameters: frozen dataclasses loaded from TOML.

Every key has a unit and a meaning in the comment beside it; validation lives
in one place (:func:`validate`), and every mistake raises :class:`ConfigError`
naming the file, the dotted key and, for typos, the nearest valid key.
"""

from __future__ import annotations

import contextlib
import difflib
import math
import re
import tomllib
import typing
import warnings
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from .boundary import segment_nodes, side_axis
from .errors import ConfigError
from .layouts import group_points, robot_positions, sensor_count
from .render.layout import MIN_MAP_PX, FieldLayout


INF = math.inf
# k dt_s (1/hx^2 + 1/hy^2) the automatic substeps keep to: below the explicit
# scheme's limit 1/2, with a margin (docs/model.md §2)
STABLE_NUMBER = 0.45


# --- the schema -------------------------------------------------------------
# Every key is declared with _key(default, unit, meaning): the unit ("" for a
# count, a flag, a word or a pure number) and the meaning are the field's
# metadata, which `python -m taichi_mas.usage_doc` writes into docs/usage.md.

def _key(default, unit: str, doc: str):
    """A schema key with its default, unit and one-sentence meaning (a dict
    default is a free-form table, built fresh for every instance)."""
    meta = {"unit": unit, "doc": doc}
    if default is dict:
        return field(default_factory=dict, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class Grid:
    nx: int = _key(31, "", "nodes along x, boundary nodes included: hx = Lx/(nx-1); at least 3 (docs/model.md §1)")
    ny: int = _key(31, "", "nodes along y, boundary nodes included: hy = Ly/(ny-1); nx != ny is allowed")
    Lx: float = _key(1.0, "length", "domain width: the domain is [0, Lx] x [0, Ly]")
    Ly: float = _key(1.0, "length", "domain height")


@dataclass(frozen=True)
class Time:
    T: float = _key(5.0, "s", "simulated time; a whole number of dt (docs/model.md §2)")
    dt: float = _key(0.002, "s", "control step: sensors, cells, release and robots advance once per dt (docs/model.md §11)")
    substeps: int = _key(0, "", "field substeps per control step; 0 = the smallest s with k (dt/s) (1/hx^2 + 1/hy^2) "
                                "<= 0.45; an unstable value is refused (docs/model.md §2)")


@dataclass(frozen=True)
class Diffusion:
    k: float = _key(0.01, "length^2/s", "diffusivity of the pollutant")


@dataclass(frozen=True)
class Segment:
    range: tuple[float, ...] = _key((), "length", "[from, to] along the side (y on x0/x1, x on y0/y1), both ends' "
                                              "nodes included; required (docs/model.md §3)")
    type: str = _key("", "", '"dirichlet" | "robin", as a side\'s; required')
    C: float = _key(0.0, "concentration", "Dirichlet value: rho = C on the segment's nodes")
    C1: float = _key(0.0, "concentration/length", "Robin constant: d rho/dn = C1 + C2 rho, n outward (C1 > 0: inflow)")
    C2: float = _key(0.0, "1/length", "Robin coefficient")


@dataclass(frozen=True)
class Side:
    type: str = _key("robin", "", '"dirichlet": rho = C; "robin": d rho/dn = C1 + C2 rho, n outward '
                                  "(paper eqs. 4-5; C1 = C2 = 0 is zero flux)")
    C: float = _key(0.0, "concentration", "Dirichlet value")
    C1: float = _key(0.0, "concentration/length", "Robin constant (C1 > 0: inflow of k C1 per unit length of side)")
    C2: float = _key(0.0, "1/length", "Robin coefficient")
    segments: tuple[Segment, ...] = _key((), "", "parts of the side with a condition of their own, any number")


@dataclass(frozen=True)
class Boundary:
    x0: Side = _key(Side(), "", "side x = 0")
    x1: Side = _key(Side(), "", "side x = Lx")
    y0: Side = _key(Side(), "", "side y = 0")
    y1: Side = _key(Side(), "", "side y = Ly")


@dataclass(frozen=True)
class Initial:
    type: str = _key("zero", "", '"zero" | "gaussian" | "file": the field at t = 0 (docs/model.md §1)')
    amplitude: float = _key(1.0, "concentration", "gaussian: peak value")
    center: tuple[float, float] = _key((0.5, 0.5), "length", "gaussian: centre [x, y]")
    sigma: float = _key(0.05, "length", "gaussian: standard deviation")
    path: str = _key("", "", "file: a .npy of shape (nx, ny), index [i, j] = node (i hx, j hy); relative to the config")


@dataclass(frozen=True)
class Source:
    strength: float = _key(0.0, "mass/s", "A0, the rate at which the source adds mass (the trapezoid integral "
                                          "of rho, docs/model.md §4)")
    profile: str = _key("constant", "", '"constant": A0; "exp": A0 exp(-decay t), t the simulation time')
    decay: float = _key(1.0, "1/s", 'decay rate of profile "exp"')
    t_on: float = _key(0.0, "s", "the source is on for t_on <= t < t_off")
    t_off: float = _key(INF, "s", "end of the source (inf: never)")
    position: tuple[float, float] = _key((), "length", "[x, y] where it is at t = 0, the first point of its path; "
                                                      "required")
    waypoints: tuple[tuple[float, float], ...] = _key((), "length", "further points it visits in order, resting at "
                                                                    "the last")
    speed: float = _key(0.0, "length/s", "speed along the waypoints")


@dataclass(frozen=True)
class SensorGroup:
    """Sensors that move (docs/model.md §5.1): given as points, or as a mesh
    like sensors.layout = "mesh"; they follow a waypoint path together or,
    with steer = "controller", the targets a controller returns."""
    points: tuple[tuple[float, float], ...] = _key((), "length", "the group's sensors at t = 0; or the mesh below")
    nx: int = _key(0, "", "mesh (when points is empty): points along x")
    ny: int = _key(0, "", "mesh: points along y")
    x_range: tuple[float, float] = _key((0.0, 0.0), "length", "mesh: first and last x")
    y_range: tuple[float, float] = _key((0.0, 0.0), "length", "mesh: first and last y")
    steer: str = _key("path", "", '"path": the group keeps its shape along the waypoints; "controller": double '
                                  "integrators steered to the sensor_target of control.controller")
    waypoints: tuple[tuple[float, float], ...] = _key((), "length", "path: where the group's first sensor goes "
                                                                    "next, in order; the whole group must stay inside")
    speed: float = _key(0.0, "length/s", "path: speed along the waypoints; rests at the last one")
    k_p: float = _key(3.0, "1/s^2", "controller: proportional gain toward the target (the group's own, not robots.k_p)")
    k_v: float = _key(1.0, "1/s", "controller: viscous damping")
    a_max: float = _key(1.0, "length/s^2", "controller: force (acceleration) saturation")


@dataclass(frozen=True)
class Sensors:
    layout: str = _key("mesh", "", '"mesh" (nx x ny points over x_range, y_range) | "nodes" (every stride-th node) '
                                   '| "list" (points) | "none"; the static sensors (docs/model.md §5)')
    nx: int = _key(29, "", "mesh: points along x")
    ny: int = _key(29, "", "mesh: points along y")
    x_range: tuple[float, float] = _key((1 / 30, 29 / 30), "length", "mesh: first and last x")
    y_range: tuple[float, float] = _key((1 / 30, 29 / 30), "length", "mesh: first and last y")
    stride: int = _key(1, "", "nodes: every stride-th grid node along each axis, boundary included")
    points: tuple[tuple[float, float], ...] = _key((), "length", "list: the sensor positions")
    noise_std: float = _key(0.0, "concentration", "standard deviation of the additive Gaussian reading noise")
    noise_seed: int = _key(0, "", "seed of that noise (counter-based: the same in a batch as alone)")
    safe_min: float = _key(-0.001, "concentration", "safe band lower bound: below it a sensor is overdosed "
                                                    "(paper Sec. V)")
    safe_max: float = _key(0.02, "concentration", "safe band upper bound")
    groups: tuple[SensorGroup, ...] = _key((), "", "sensors that move, any number, numbered after the layout's "
                                                   "(docs/model.md §5.1)")


@dataclass(frozen=True)
class Robots:
    layout: str = _key("list", "", '"list": positions; "grid": count robots on a near-square lattice; '
                                   '"random": count robots, uniform, seeded')
    positions: tuple[tuple[float, float], ...] = _key((), "length", "list: initial positions, robot 1 first")
    count: int = _key(0, "", 'robots for layouts "grid" and "random"')
    seed: int = _key(0, "", 'seed of layout "random"')
    k_p: float = _key(3.0, "1/s^2", "proportional gain toward the centroid: F = -k_p (p - c) - k_v v + F_rep "
                                    "(paper eq. 10)")
    k_v: float = _key(1.0, "1/s", "viscous damping (paper eq. 10)")
    a_max: float = _key(1.0, "length/s^2", "force (acceleration) saturation: |F| <= a_max")
    t_react: float = _key(0.2, "s", "robots idle (no motion, no release) before this time; inf: never act")


@dataclass(frozen=True)
class Control:
    mode: str = _key("cvt", "", '"cvt" | "uniform" (robots stay where they start) | "uncontrolled" (no release) '
                                "(docs/model.md §10)")
    K_c: float = _key(0.0, "mass/s per concentration", "release gain: u_i = max(0, K_c x mean reading of cell i) "
                                                       "(docs/model.md §7)")
    period: float = _key(0.1, "s", "cells and centroids are recomputed every period; a whole multiple of time.dt")
    controller: str = _key("", "", 'a law of your own instead of the CVT law: "module.path:Class" or '
                                   '"path/to/file.py:Class" (docs/model.md §14)')
    params: dict = _key(dict, "", "keyword arguments of that class ([control.params])")


@dataclass(frozen=True)
class Voronoi:
    model: str = _key("exact", "", '"exact" | "gabriel" (the paper\'s distributed approximation, Sec. IV-A; '
                                   "docs/model.md §6)")
    comm_radius: tuple[float, ...] = _key((INF,), "length", "gabriel: R_i, how far robot i hears; one value for all "
                                                            "robots, or one per robot")
    max_overlap: int = _key(8, "", "gabriel: most cells one sensor may belong to (storage bound; exceeded: the run "
                                   "stops naming it)")
    max_neighbours: int = _key(32, "", "gabriel: most Voronoi neighbours one robot may have (storage bound)")


@dataclass(frozen=True)
class Obstacle:
    waypoints: tuple[tuple[float, float], ...] = _key((), "length", "its path, at least one point")
    speed: float = _key(0.3, "length/s", "speed along the path; rests at the last waypoint (docs/model.md §9)")
    radius: float = _key(0.0, "length", "its radius: distances are to the surface")


@dataclass(frozen=True)
class Avoidance:
    rho_0: float = _key(0.05, "length", "influence range of the repulsive field (paper eq. 8)")
    eta: float = _key(0.04, "length^3/s^2", "gain of the repulsive field (paper eq. 8)")


@dataclass(frozen=True)
class Render:
    enabled: bool = _key(True, "", "write an animation with `taichi-mas run` (--no-render: none)")
    stride: int = _key(25, "", "control steps between frames")
    fps: float = _key(20.0, "1/s", "frames per second of the animation, at most 100")
    width: int = _key(1024, "px", "frame width (the paper view: two panels side by side)")
    height: int = _key(512, "px", "frame height")
    vmax: float = _key(0.0, "concentration", "colour range +-vmax, fixed for all frames; 0 = chosen from the run, "
                                             "rounded up: its largest |rho| (paper view), render.percentile (field "
                                             "view)")
    max_view: int = _key(512, "", "the paper view draws the field from at most this many nodes a side (the field "
                                  "view aggregates every node)")
    palette_colors: int = _key(256, "", "GIF palette size (quantisation), 2..256")
    format: str = _key("gif", "", '"gif" | "mp4" (mp4 needs the extra mp4: imageio-ffmpeg)')
    view: str = _key("auto", "", '"auto" | "paper" (3D surface beside the top view with cells) | "field" (the field '
                                 'big, robots as dots); auto = field above 64 robots or 1024^2 nodes (docs/usage.md)')
    window: tuple[float, ...] = _key((), "length", "field view: [x0, x1, y0, y1], the part of the domain shown; "
                                                   "[] = all of it")
    percentile: float = _key(95.0, "%", "field view: the colour range is this percentile of |rho| over the pixels "
                                        "above the safe level, all frames (100 = the largest); render.vmax > 0 wins")
    snapshots: tuple[float, ...] = _key((0.6, 1.0, 1.3, 1.8, 3.0, 3.9, 4.2), "s",
                                        "times whose field is saved to snapshots.npz, with t = 0; [] = none")


@dataclass(frozen=True)
class Run:
    engine: str = _key("auto", "", '"auto" | "fused" (one kernel runs many steps) | "parallel" (per node, '
                                   'CPU-tuned) | "gpu": the driver of the control step')
    chunk_steps: int = _key(0, "", "control steps per kernel launch / tracker check; 0 = automatic")
    fuse_substeps: int = _key(16, "", "large grids on a CPU: at most this many substeps fused per pass over memory "
                                      "(temporal blocking), 1..16; 1 = one pass per substep (docs/performance.md)")
    seed: int = _key(0, "", "Taichi's random seed")
    checkpoint_every: float = _key(60.0, "s", "wall time between checkpoints of `run --out DIR`; 0 = never (SIGINT "
                                              "or SIGTERM saves one anyway; `taichi-mas run --resume DIR` goes on)")


@dataclass(frozen=True)
class Scenario:
    name: str = _key("scenario", "", "the run's name: the animation is <name>.gif in the output folder")
    description: str = _key("", "", "free text, echoed into summary.json")
    grid: Grid = _key(Grid(), "", "the node-centred grid over the domain")
    time: Time = _key(Time(), "", "run length and steps")
    diffusion: Diffusion = _key(Diffusion(), "", "the diffusion equation")
    boundary: Boundary = _key(Boundary(), "", "each side's condition")
    initial: Initial = _key(Initial(), "", "the field at t = 0")
    sources: tuple[Source, ...] = _key((), "", "point sources of pollutant, any number")
    sensors: Sensors = _key(Sensors(), "", "the sensors and the safe band")
    robots: Robots = _key(Robots(), "", "the mobile actuators")
    control: Control = _key(Control(), "", "the control law")
    voronoi: Voronoi = _key(Voronoi(), "", "how the robots' cells are formed")
    obstacles: tuple[Obstacle, ...] = _key((), "", "moving obstacles the robots avoid, any number")
    avoidance: Avoidance = _key(Avoidance(), "", "the repulsive field (docs/model.md §9)")
    render: Render = _key(Render(), "", "the animation and snapshots")
    run: Run = _key(Run(), "", "how the run executes (drivers, checkpoints): not the model")
    sweep: dict = _key(dict, "", "a parameter sweep (section Sweeps), read only by `taichi-mas sweep`")
    source_file: str = field(default="", metadata={"unit": "", "doc": "where it was loaded from", "toml": False})
    overrides: tuple[str, ...] = field(default=(), metadata={"unit": "", "doc": "the --set items it was loaded with, "
                                                             "for messages", "toml": False})

    # derived quantities used everywhere ------------------------------------
    @property
    def hx(self) -> float:
        return self.grid.Lx / (self.grid.nx - 1)

    @property
    def hy(self) -> float:
        return self.grid.Ly / (self.grid.ny - 1)

    @property
    def n_steps(self) -> int:
        return int(round(self.time.T / self.time.dt))

    @property
    def period_steps(self) -> int:
        return int(round(self.control.period / self.time.dt))

    @property
    def react_step(self) -> int:
        """The first step robots act; beyond the run (t_react = inf: never) it
        is capped where the kernels' 32-bit step counter is."""
        q = self.robots.t_react / self.time.dt
        return MAX_INDEX if q >= MAX_INDEX else int(math.ceil(q - 1e-9))

    def stability_number(self, dt_s: float | None = None) -> float:
        """k dt_s (1/hx^2 + 1/hy^2) for a substep dt_s (default dt): inf, not
        an exception, where the grid is too fine for floating point."""
        def inv2(h):
            return INF if h * h == 0 else 1 / (h * h)
        return self.diffusion.k * (self.time.dt if dt_s is None else dt_s) * (inv2(self.hx) + inv2(self.hy))

    def stable_substeps(self) -> int:
        """Smallest s with k*(dt/s)*(1/hx^2+1/hy^2) <= 0.45 (docs/model.md §2)."""
        return max(1, math.ceil(self.stability_number() / STABLE_NUMBER - 1e-12))

    @property
    def substeps(self) -> int:
        return self.time.substeps or self.stable_substeps()

    @property
    def robot_positions(self) -> tuple[tuple[float, float], ...]:
        return robot_positions(self)

    @property
    def n_robots(self) -> int:
        # counted, not generated: a budget must size a swarm before building it
        return len(self.robots.positions) if self.robots.layout == "list" else self.robots.count


TOP_LEVEL_NOT_KEYS = {"source_file", "overrides"}


# --- loading ----------------------------------------------------------------

def read_toml(path: str | Path, what: str = "the config") -> dict:
    """The TOML file at path as data; a ConfigError in one line where it
    cannot be read, is not UTF-8 text (as TOML must be) or is not TOML."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read {what} ({e.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise ConfigError(f"{path}: not UTF-8 text (byte 0x{raw[e.start]:02x} on line {line}); a TOML file must "
                          "be UTF-8: save it as UTF-8, or replace that character") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None


def load(path: str | Path, overrides: typing.Sequence[str] = ()) -> Scenario:
    """Read a TOML scenario, apply ``dotted.key=value`` overrides, validate."""
    return from_dict(read_toml(path), overrides, source=str(Path(path)))


def from_dict(data: dict, overrides: typing.Sequence[str] = (), source: str = "<dict>") -> Scenario:
    data = _deepcopy(data)
    for item in overrides:
        apply_override(data, item, f"{source} --set {item}")
    sc = _build(Scenario, data, "", source)
    sc = replace(sc, source_file=source, overrides=tuple(overrides))
    with naming_overrides(sc):
        validate(sc)
    for message in no_effect(sc):
        warnings.warn(message, ConfigWarning, stacklevel=2)
    return sc


class ConfigWarning(UserWarning):
    """A key that is set but has no effect, given the keys beside it."""


def no_effect(sc: Scenario) -> list[str]:
    """What sc sets away from its default that changes nothing: the keys of
    another initial.type, the decay of a source that does not decay."""
    s = sc.source_file or "<config>"
    out = []
    ini, default = sc.initial, Initial()
    if ini.type != "file" and ini.path != default.path:
        out.append(f"{s}: initial.path = {ini.path!r} has no effect: it is read when initial.type = 'file' "
                   f"(here {ini.type!r})")
    if ini.type != "gaussian":
        for name in ("amplitude", "center", "sigma"):
            if getattr(ini, name) != getattr(default, name):
                out.append(f"{s}: initial.{name} has no effect: it shapes initial.type = 'gaussian' (here {ini.type!r})")
    for i, src in enumerate(sc.sources):
        if src.profile != "exp" and src.decay != Source().decay:
            out.append(f"{s}: sources.{i}.decay has no effect: it is the rate of profile = 'exp' "
                       f"(here {src.profile!r})")
    return out


@contextlib.contextmanager
def naming_overrides(sc: Scenario):
    """Re-raise a ConfigError about sc's own file so that it names the --set
    that gave the key at fault, where one did. Checks made when a run starts
    (the driver's refusals, the controller's loading) use it as validate does."""
    try:
        yield
    except ConfigError as e:
        source = sc.source_file
        item = _override_at_fault(e.keys, sc.overrides)
        if item is None or not str(e).startswith(f"{source}: ") or f"{source} --set " in str(e):
            raise
        raise type(e)(f"{source} --set {item}: {str(e)[len(source) + 2:]}", key=e.keys) from None


def _dotted(key: str) -> str:
    """robots.positions[2] (robot 3) -> robots.positions.2"""
    return re.sub(r"\[(\d+)\]", r".\1", key.split(" ")[0])


def _override_at_fault(keys, overrides) -> str | None:
    """The last --set that gave one of keys (or a table above or an entry
    below one), else None (the file's own value is at fault)."""
    for item in reversed(list(overrides)):
        o = _dotted(item.split("=", 1)[0].strip())
        for k in map(_dotted, keys):
            if o == k or o.startswith(k + ".") or k.startswith(o + "."):
                return item
    return None


def _deepcopy(d):
    if isinstance(d, dict):
        return {k: _deepcopy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deepcopy(v) for v in d]
    return d


def apply_override(data: dict, item: str, source: str = "--set") -> None:
    """``grid.nx=64`` -> data['grid']['nx'] = 64, typed by the schema."""
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected dotted.key=value, e.g. --set grid.nx=64")
    key, raw = item.split("=", 1)
    key = key.strip()
    parts = key.split(".")
    typ = schema_type(key, source)
    value = _parse_value(raw.strip(), typ, key)
    # one entry of a list (sources.0={...}, robots.positions.1=[0.2, 0.3]) is
    # checked as an entry; a wrong type is the --set's fault, not the file's
    elem = None
    if parts[-1].isdigit() and typing.get_origin(typ) is tuple and typing.get_args(typ)[-1] is Ellipsis:
        elem = typing.get_args(typ)[0]
    if elem is None:
        _coerce(typ, value, key, source)
    elif is_dataclass(elem):
        _build(elem, value, key + ".", source)
    else:
        _coerce(elem, value, key, source)
    node = data
    for i, p in enumerate(parts[:-1]):
        if p.isdigit():  # sources.0.strength
            idx = int(p)
            if not isinstance(node, list) or idx >= len(node):
                where = ".".join(parts[:i])
                n = len(node) if isinstance(node, list) else 0
                have = f"it has {n}: {where}.0 .. {where}.{n - 1}" if n > 1 else \
                    f"it has one: {where}.0" if n == 1 else "it has none"
                raise ConfigError(f"--set {key}: there is no entry {idx} in {where} ({have})")
            node = node[idx]
        else:
            node = node.setdefault(p, [] if parts[i + 1].isdigit() else {})
    if elem is None:
        node[parts[-1]] = value
        return
    idx, n, where = int(parts[-1]), len(node), ".".join(parts[:-1])  # node: the list (setdefault above)
    if idx > n:
        raise ConfigError(f"--set {key}: there is no entry {idx} in {where} "
                          f"(it has {n}; the next one is added as {where}.{n})")
    if idx == n:
        node.append(value)
    else:
        node[idx] = value


def schema_type(key: str, source: str = "--set"):
    """The annotation of a dotted key (list-of-table indices allowed)."""
    cls: Any = Scenario
    hints = None
    typ = None
    parts = key.split(".")
    for i, p in enumerate(parts):
        if p.isdigit():
            continue
        if not (isinstance(cls, type) and is_dataclass(cls)):
            raise ConfigError(f"{source}: {key!r}: {'.'.join(parts[:i])} has no sub-keys")
        hints = typing.get_type_hints(cls)
        names = [f.name for f in fields(cls) if f.name not in TOP_LEVEL_NOT_KEYS]
        if p not in names:
            raise ConfigError(_unknown(source, ".".join(parts[:i + 1]), p, names))
        typ = hints[p]
        if typ is dict and i < len(parts) - 1:
            return typing.Any  # control.params.gain: a free-form table's entry, any TOML value
        inner = _tuple_of_dataclass(typ)
        cls = inner if inner else typ
    return typ


def _tuple_of_dataclass(typ):
    if typing.get_origin(typ) is tuple:
        args = typing.get_args(typ)
        if len(args) == 2 and args[1] is Ellipsis and is_dataclass(args[0]):
            return args[0]
    return None


def _parse_value(raw: str, typ, key: str):
    try:
        val = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        val = raw  # a bare word: a string
    if typ is float and isinstance(val, str) and val.lower() in ("inf", "+inf"):
        val = INF
    return val


def _unknown(source: str, dotted: str, name: str, valid: list[str]) -> str:
    near = difflib.get_close_matches(name, valid, n=1, cutoff=0.5)
    hint = f"; did you mean {'.'.join(dotted.split('.')[:-1] + [near[0]])!r}?" if near else ""
    return (f"{source}: unknown key {dotted!r}{hint} "
            f"(valid here: {', '.join(valid)})")


def _build(cls, data, prefix: str, source: str):
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: {prefix.rstrip('.') or 'the config'} must be a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in fields(cls) if f.name not in TOP_LEVEL_NOT_KEYS]
    for k in data:
        if k not in names:
            raise ConfigError(_unknown(source, f"{prefix}{k}", k, names))
    kw = {}
    for f in fields(cls):
        if f.name not in data:
            continue
        kw[f.name] = _coerce(hints[f.name], data[f.name], f"{prefix}{f.name}", source)
    return cls(**kw)


def _coerce(typ, val, key: str, source: str):
    if typ is typing.Any:
        return val
    if is_dataclass(typ):
        return _build(typ, val, key + ".", source)
    if typ is dict:
        if not isinstance(val, dict):
            raise ConfigError(f"{source}: {key} must be a table")
        return val
    inner = _tuple_of_dataclass(typ)
    if inner is not None:
        if isinstance(val, dict):
            val = [val]
        if not isinstance(val, list):
            raise ConfigError(f"{source}: {key} must be a list of tables ([[{key}]])")
        return tuple(_build(inner, v, f"{key}.{i}.", source) for i, v in enumerate(val))
    if typ is bool:
        if not isinstance(val, bool):
            raise ConfigError(f"{source}: {key} must be true or false, got {val!r}")
        return val
    if typ is int:
        if isinstance(val, bool) or not isinstance(val, int):
            if isinstance(val, float) and val.is_integer() and abs(val) <= 2 ** 53:  # exactly an integer
                return int(val)
            raise ConfigError(f"{source}: {key} must be an integer, got {val!r}")
        return val
    if typ is float:
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise ConfigError(f"{source}: {key} must be a number, got {val!r}")
        return float(val)
    if typ is str:
        if not isinstance(val, str):
            raise ConfigError(f"{source}: {key} must be a string, got {val!r}")
        return val
    if typing.get_origin(typ) is tuple:
        args = typing.get_args(typ)
        if isinstance(val, (int, float)) and not isinstance(val, bool) and args[-1] is Ellipsis and args[0] is float:
            val = [val]  # comm_radius = 2.0 means the same for every robot
        if not isinstance(val, list):
            raise ConfigError(f"{source}: {key} must be a list, got {val!r}")
        if args[-1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{key}[{i}]", source) for i, v in enumerate(val))
        if len(val) != len(args):
            raise ConfigError(f"{source}: {key} must have {len(args)} entries, got {len(val)}")
        return tuple(_coerce(a, v, f"{key}[{i}]", source) for i, (a, v) in enumerate(zip(args, val)))
    raise TypeError(f"unsupported schema type {typ} for {key}")  # a bug in the schema, not the config


# --- validation -------------------------------------------------------------

FIELD_VIEW_ROBOTS = 64  # render.view = "auto": more robots than this get the field view
FIELD_VIEW_NODES = 1024 * 1024  # and so do grids of more nodes than this
FIELD_MIN_FRAME = (400, 300)  # the smallest frame whose field view keeps its bars and labels apart


def render_view(sc) -> str:
    """"paper" or "field": render.view, with "auto" resolved by the run's size."""
    v = sc.render.view
    if v == "auto":
        return "field" if sc.n_robots > FIELD_VIEW_ROBOTS or sc.grid.nx * sc.grid.ny > FIELD_VIEW_NODES else "paper"
    return v


CHOICES = {
    "boundary.*.type": ("dirichlet", "robin"),
    "initial.type": ("zero", "gaussian", "file"),
    "sources.*.profile": ("constant", "exp"),
    "sensors.layout": ("mesh", "nodes", "list", "none"),
    "sensors.groups.*.steer": ("path", "controller"),
    "robots.layout": ("list", "grid", "random"),
    "control.mode": ("cvt", "uniform", "uncontrolled"),
    "voronoi.model": ("exact", "gabriel"),
    "run.engine": ("auto", "fused", "parallel", "gpu"),
    "render.format": ("gif", "mp4"),
    "render.view": ("auto", "paper", "field"),
}


def _choice(src, key, val, choices):
    if val not in choices:
        near = difflib.get_close_matches(val, choices, n=1, cutoff=0.4)
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise ConfigError(f"{src}: {key} = {val!r} is not one of {', '.join(map(repr, choices))}{hint}", key=key)


def _positive(src, key, val, allow_zero=False, finite=True):
    """finite=False: inf is allowed (a radius that reaches everything)."""
    if not math.isfinite(val) and (finite or val != INF) or (val < 0 if allow_zero else val <= 0):
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{src}: {key} = {val!r} must be {'finite and ' if not math.isfinite(val) else ''}{bound}",
                          key=key)


MAX_INDEX = 2 ** 31 - 1  # Taichi indexes a field, and the kernels count steps, with 32-bit integers


def _int_range(src, key, val, lo, hi=MAX_INDEX, why=""):
    if not lo <= val <= hi:
        raise ConfigError(f"{src}: {key} = {val!r} must be in {lo}..{hi:,}{why}", key=key)


def _finite(src, key, val):
    if not math.isfinite(val):
        raise ConfigError(f"{src}: {key} = {val!r} must be a finite number", key=key)


def _count(src, keys, num, den, what, fix):
    """num/den as a whole count of steps that the kernels' 32-bit counters hold."""
    q = num / den
    if not math.isfinite(q) or q > MAX_INDEX - 1:
        raise ConfigError(f"{src}: {keys[0]} / {keys[1]} = {q:.3g} {what}: more than the {MAX_INDEX - 1:,} that "
                          f"the kernels' 32-bit step counters hold; {fix}", key=keys)


def _inside(src, key, pt, sc: Scenario, keys=()):
    """keys: the config keys that place pt, when key (a description) is not one."""
    x, y = pt
    if not (0 <= x <= sc.grid.Lx and 0 <= y <= sc.grid.Ly):
        raise ConfigError(f"{src}: {key} = ({x}, {y}) lies outside the domain "
                          f"[0, {sc.grid.Lx}] x [0, {sc.grid.Ly}]; move it inside or enlarge grid.Lx/grid.Ly",
                          key=(*(keys or (key,)), "grid.Lx", "grid.Ly"))


def _segments(src, sc: Scenario, name: str) -> None:
    """The segments of one side: a type, finite constants, a range inside the
    side that holds at least one node, no node in two segments (docs/model.md §3)."""
    axis, length, h = side_axis(sc, name)
    taken = {}  # node index -> the segment holding it
    for k, seg in enumerate(getattr(sc.boundary, name).segments):
        key = f"boundary.{name}.segments.{k}"
        if not seg.type:
            raise ConfigError(f"{src}: {key} needs a type: type = 'dirichlet' (with C) or 'robin' (with C1, C2)",
                              key=f"{key}.type")
        _choice(src, f"{key}.type", seg.type, CHOICES["boundary.*.type"])
        for a in ("C", "C1", "C2"):
            _finite(src, f"{key}.{a}", getattr(seg, a))
        if len(seg.range) != 2 or not all(math.isfinite(v) for v in seg.range):
            raise ConfigError(f"{src}: {key}.range = {list(seg.range)} must be two finite numbers [from, to], the "
                              f"{axis} the segment spans along side {name}", key=f"{key}.range")
        lo, hi = seg.range
        if not 0 <= lo <= hi <= length:
            raise ConfigError(f"{src}: {key}.range = [{lo:g}, {hi:g}] must satisfy 0 <= from <= to <= {length:g} "
                              f"(side {name} spans {axis} in [0, {length:g}])",
                              key=(f"{key}.range", "grid.Lx", "grid.Ly"))
        n0, n1 = segment_nodes(sc, name, seg)
        if n0 > n1:
            raise ConfigError(f"{src}: {key}.range = [{lo:g}, {hi:g}] holds no node: the nodes of side {name} lie "
                              f"every {h:.6g} in {axis}; widen it to hold one", key=(f"{key}.range", "grid.nx", "grid.ny"))
        for n in range(n0, n1 + 1):
            if n in taken:
                raise ConfigError(f"{src}: {key} and boundary.{name}.segments.{taken[n]} both hold the node at "
                                  f"{axis} = {n * h:.6g}: a node has one condition; end one of them a node short "
                                  f"(nodes lie every {h:.6g})", key=(f"{key}.range", f"boundary.{name}.segments.{taken[n]}.range"))
            taken[n] = k


def _sensor_groups(src, sc: Scenario) -> None:
    """Each moving group: its sensors, its way of moving, a path that keeps
    every sensor inside the domain (docs/model.md §5.1)."""
    for k, g in enumerate(sc.sensors.groups):
        key = f"sensors.groups.{k}"
        _choice(src, f"{key}.steer", g.steer, CHOICES["sensors.groups.*.steer"])
        if g.points and (g.nx or g.ny):
            raise ConfigError(f"{src}: {key} gives both points and a mesh (nx, ny): give one",
                              key=(f"{key}.points", f"{key}.nx", f"{key}.ny"))
        if not g.points:
            if g.nx < 1 or g.ny < 1:
                raise ConfigError(f"{src}: {key} needs its sensors: points = [[x, y], ...], or a mesh nx, ny >= 1 "
                                  "with x_range, y_range", key=(f"{key}.points", f"{key}.nx", f"{key}.ny"))
            for a, n, r in (("x", g.nx, g.x_range), ("y", g.ny, g.y_range)):
                if len(r) != 2 or n > 1 and not r[0] < r[1]:
                    raise ConfigError(f"{src}: {key}.{a}_range = {list(r)} must be [first, last] with first < last "
                                      f"for {key}.n{a} = {n} points (the mesh's first and last {a})",
                                      key=(f"{key}.{a}_range", f"{key}.n{a}"))
        for j, p in enumerate(group_points(g)):
            _inside(src, f"{key}.points[{j}]" if g.points else f"{key} (mesh point {j})", p, sc,
                    (f"{key}.points",) if g.points else (f"{key}.x_range", f"{key}.y_range"))
        if g.steer == "path":
            if g.waypoints and not g.speed > 0:
                raise ConfigError(f"{src}: {key} has waypoints and speed = {g.speed:g}: it would never leave its "
                                  "start; give a speed > 0, or drop the waypoints for sensors that stay put",
                                  key=(f"{key}.speed", f"{key}.waypoints"))
            set_gains = [a for a, v in (("k_p", g.k_p), ("k_v", g.k_v), ("a_max", g.a_max))
                         if v != getattr(SensorGroup, a)]
            if set_gains:
                raise ConfigError(f"{src}: {key} sets {', '.join(set_gains)}, which steer a group with steer = "
                                  "'controller'; a path group moves at its speed: drop them, or set steer = "
                                  "'controller'", key=tuple(f"{key}.{a}" for a in set_gains) + (f"{key}.steer",))
            _positive(src, f"{key}.speed", g.speed, allow_zero=True)
            pts = group_points(g)
            anchor = pts[0]
            for j, w in enumerate(g.waypoints):
                _finite(src, f"{key}.waypoints[{j}]", w[0])
                _finite(src, f"{key}.waypoints[{j}]", w[1])
                # the group moves rigidly along straight legs and the domain is convex: inside at every
                # waypoint is inside all the way
                moved = pts + (np.asarray(w, dtype=np.float64) - anchor)
                Lx, Ly = sc.grid.Lx, sc.grid.Ly
                out = np.flatnonzero((moved[:, 0] < 0) | (moved[:, 0] > Lx) | (moved[:, 1] < 0) | (moved[:, 1] > Ly))
                if len(out):
                    m = int(out[0])
                    raise ConfigError(f"{src}: {key}.waypoints[{j}] = ({w[0]:g}, {w[1]:g}) takes the group's sensor "
                                      f"{m} (from 0) to ({moved[m, 0]:g}, {moved[m, 1]:g}), outside the domain [0, {Lx:g}] x "
                                      f"[0, {Ly:g}] (the group keeps its shape: its first sensor goes to each "
                                      "waypoint); move the waypoint in", key=(f"{key}.waypoints", "grid.Lx", "grid.Ly"))
        else:
            if g.waypoints or g.speed:
                raise ConfigError(f"{src}: {key}.steer = 'controller' moves the group by the controller's "
                                  "sensor_target, not by waypoints and speed: drop them, or set steer = 'path'",
                                  key=(f"{key}.waypoints", f"{key}.speed", f"{key}.steer"))
            if not sc.control.controller:
                raise ConfigError(f"{src}: {key}.steer = 'controller' needs control.controller, the law that "
                                  "returns the sensors' targets (docs/model.md §14)",
                                  key=(f"{key}.steer", "control.controller"))
            _positive(src, f"{key}.k_p", g.k_p, allow_zero=True)
            _positive(src, f"{key}.k_v", g.k_v, allow_zero=True)
            _positive(src, f"{key}.a_max", g.a_max)


def validate(sc: Scenario) -> None:
    """Every range check in one place; raises ConfigError."""
    s = sc.source_file or "<config>"
    if not sc.name.strip() or sc.name.startswith(("/", "\\")) or ".." in sc.name.replace("\\", "/").split("/"):
        raise ConfigError(f"{s}: name = {sc.name!r} names the animation file (<name>.gif) inside the output folder: "
                          "give a non-empty name that is not an absolute path and has no '..'", key="name")
    g = sc.grid
    for key in ("nx", "ny"):
        if getattr(g, key) < 3:
            raise ConfigError(f"{s}: grid.{key} = {getattr(g, key)} must be >= 3 (two boundary nodes and one inside)", key=f"grid.{key}")
    if 2 * g.nx * g.ny > MAX_INDEX:
        gb = 2 * g.nx * g.ny * 8 / 2 ** 30
        raise ConfigError(f"{s}: grid.nx x grid.ny = {g.nx:,} x {g.ny:,} nodes is too many: the field alone needs "
                          f"{gb:.3g} GiB of memory in f64 ({gb / 2:.3g} GiB in f32), and Taichi indexes a field with "
                          f"32-bit integers: its two time levels need 2 nx ny <= {MAX_INDEX:,} (at most 32,767 x "
                          "32,767 nodes); use a coarser grid", key=("grid.nx", "grid.ny"))
    _positive(s, "grid.Lx", g.Lx)
    _positive(s, "grid.Ly", g.Ly)
    _positive(s, "time.T", sc.time.T)
    _positive(s, "time.dt", sc.time.dt)
    _count(s, ("time.T", "time.dt"), sc.time.T, sc.time.dt, "steps", "use a larger time.dt or a shorter time.T")
    if abs(sc.n_steps * sc.time.dt - sc.time.T) > 1e-9 * sc.time.T:
        raise ConfigError(f"{s}: time.T = {sc.time.T} is not a whole number of time.dt = {sc.time.dt}", key=("time.T", "time.dt"))
    _positive(s, "diffusion.k", sc.diffusion.k, allow_zero=True)
    _int_range(s, "time.substeps", sc.time.substeps, 0, why=" (0 = automatic)")
    lam = sc.stability_number()
    if not math.isfinite(lam) or lam / STABLE_NUMBER > MAX_INDEX:
        raise ConfigError(f"{s}: diffusion.k = {sc.diffusion.k:g} with time.dt = {sc.time.dt:g} and h = "
                          f"{sc.hx:.3g} x {sc.hy:.3g} would need {lam / STABLE_NUMBER:.3g} substeps per step for "
                          "stability "
                          f"(k dt_s (1/hx^2 + 1/hy^2) <= 0.45, docs/model.md §2), more than {MAX_INDEX:,}; use a "
                          "smaller diffusion.k or time.dt, or a coarser grid",
                          key=("diffusion.k", "time.dt", "grid.nx", "grid.ny", "grid.Lx", "grid.Ly"))
    if sc.time.substeps:
        lam = sc.stability_number(sc.time.dt / sc.time.substeps)
        if lam > 0.5:
            raise ConfigError(
                f"{s}: time.substeps = {sc.time.substeps} is unstable: k*dt_s*(1/hx^2+1/hy^2) = {lam:.4g} "
                f"> 1/2 (docs/model.md §2). Use time.substeps >= {math.ceil(lam * sc.time.substeps / 0.5)} "
                f"or 0 for the automatic {sc.stable_substeps()}",
                key=("time.substeps", "time.dt", "diffusion.k", "grid.nx", "grid.ny", "grid.Lx", "grid.Ly"))
    for name in ("x0", "x1", "y0", "y1"):
        side = getattr(sc.boundary, name)
        _choice(s, f"boundary.{name}.type", side.type, CHOICES["boundary.*.type"])
        for a in ("C", "C1", "C2"):
            if not math.isfinite(getattr(side, a)):
                raise ConfigError(f"{s}: boundary.{name}.{a} must be finite", key=f"boundary.{name}.{a}")
        _segments(s, sc, name)
    ini = sc.initial
    _choice(s, "initial.type", ini.type, CHOICES["initial.type"])
    _finite(s, "initial.amplitude", ini.amplitude)
    for j, c in enumerate(ini.center):
        _finite(s, f"initial.center[{j}]", c)
    _positive(s, "initial.sigma", ini.sigma)
    if ini.type == "file":
        if not ini.path:
            raise ConfigError(f"{s}: initial.type = 'file' needs initial.path (a .npy of shape ({g.nx}, {g.ny}))", key=("initial.type", "initial.path"))
    for i, src in enumerate(sc.sources):
        k = f"sources.{i}"
        _choice(s, f"{k}.profile", src.profile, CHOICES["sources.*.profile"])
        if not math.isfinite(src.strength):
            raise ConfigError(f"{s}: {k}.strength must be finite", key=f"{k}.strength")
        _positive(s, f"{k}.decay", src.decay, allow_zero=True)
        _finite(s, f"{k}.t_on", src.t_on)
        if not src.t_off > src.t_on:
            raise ConfigError(f"{s}: {k}: t_off = {src.t_off} must be after t_on = {src.t_on}",
                              key=(f"{k}.t_on", f"{k}.t_off"))
        if len(src.position) != 2:
            raise ConfigError(f"{s}: {k}.position is required: [x, y], where the source is at t = 0"
                              + (f" (got {list(src.position)})" if src.position else ""), key=f"{k}.position")
        _inside(s, f"{k}.position", src.position, sc)
        for j, w in enumerate(src.waypoints):
            _inside(s, f"{k}.waypoints[{j}]", w, sc)
        _positive(s, f"{k}.speed", src.speed, allow_zero=True)
    se = sc.sensors
    _choice(s, "sensors.layout", se.layout, CHOICES["sensors.layout"])
    _int_range(s, "sensors.nx", se.nx, 1)
    _int_range(s, "sensors.ny", se.ny, 1)
    _int_range(s, "sensors.stride", se.stride, 1)
    _int_range(s, "sensors.noise_seed", se.noise_seed, 0, why=" (a 32-bit seed)")

    if sensor_count(sc) > MAX_INDEX // 4:
        raise ConfigError(f"{s}: {sensor_count(sc):,} sensors are too many for 32-bit field indices (at most "
                          f"{MAX_INDEX // 4:,}); use fewer (sensors.nx, sensors.ny, sensors.stride)",
                          key=("sensors.nx", "sensors.ny", "sensors.stride", "sensors.layout", "grid.nx", "grid.ny"))
    if se.layout == "mesh":
        _inside(s, "sensors.x_range/y_range (first corner)", (se.x_range[0], se.y_range[0]), sc,
                ("sensors.x_range", "sensors.y_range"))
        _inside(s, "sensors.x_range/y_range (last corner)", (se.x_range[1], se.y_range[1]), sc,
                ("sensors.x_range", "sensors.y_range"))
    if se.layout == "list":
        if not se.points:
            raise ConfigError(f"{s}: sensors.layout = 'list' needs sensors.points = [[x, y], ...]", key=("sensors.layout", "sensors.points"))
        for j, p in enumerate(se.points):
            _inside(s, f"sensors.points[{j}]", p, sc)
    _positive(s, "sensors.noise_std", se.noise_std, allow_zero=True)
    _sensor_groups(s, sc)
    _finite(s, "sensors.safe_min", se.safe_min)
    _finite(s, "sensors.safe_max", se.safe_max)
    if not se.safe_min <= se.safe_max:
        raise ConfigError(f"{s}: sensors.safe_min must be <= sensors.safe_max", key=("sensors.safe_min", "sensors.safe_max"))
    r = sc.robots
    _choice(s, "robots.layout", r.layout, CHOICES["robots.layout"])
    _int_range(s, "robots.count", r.count, 0, MAX_INDEX // 64, " (the robots' fields are indexed with 32 bits)")
    _int_range(s, "robots.seed", r.seed, 0, 2 ** 63 - 1)
    if len(r.positions) > MAX_INDEX // 64:
        raise ConfigError(f"{s}: robots.positions lists {len(r.positions):,} robots, more than {MAX_INDEX // 64:,}",
                          key="robots.positions")
    if r.layout != "list" and r.count < 1:
        raise ConfigError(f"{s}: robots.layout = {r.layout!r} needs robots.count >= 1", key=("robots.layout", "robots.count"))
    if r.layout == "list" and r.count and r.count != len(r.positions):
        raise ConfigError(f"{s}: robots.count = {r.count} but robots.positions lists {len(r.positions)}; "
                          "drop robots.count or use robots.layout = 'grid' | 'random'", key=("robots.count", "robots.positions", "robots.layout"))
    for j, p in enumerate(r.positions if r.layout == "list" else ()):  # grid and random lie inside by construction
        _inside(s, f"robots.positions[{j}] (robot {j + 1})", p, sc,
                ("robots.positions", "robots.layout", "robots.count", "robots.seed"))
    for a in ("k_p", "k_v"):
        _positive(s, f"robots.{a}", getattr(r, a), allow_zero=True)
    _positive(s, "robots.a_max", r.a_max)
    _positive(s, "robots.t_react", r.t_react, allow_zero=True, finite=False)  # inf: the robots never act
    c = sc.control
    _choice(s, "control.mode", c.mode, CHOICES["control.mode"])
    _positive(s, "control.K_c", c.K_c, allow_zero=True)
    _positive(s, "control.period", c.period)
    _count(s, ("control.period", "time.dt"), c.period, sc.time.dt, "steps", "use a shorter control.period")
    if abs(sc.period_steps * sc.time.dt - c.period) > 1e-9 or sc.period_steps < 1:
        raise ConfigError(f"{s}: control.period = {c.period} must be a whole multiple of time.dt = {sc.time.dt}", key=("control.period", "time.dt"))
    if c.controller:
        if c.mode != "cvt":
            raise ConfigError(f"{s}: control.controller replaces the CVT law (targets and release rates); "
                              f"control.mode = {c.mode!r} would drop it: leave control.mode = 'cvt'",
                              key=("control.controller", "control.mode"))
    elif c.params:
        raise ConfigError(f"{s}: control.params is for control.controller, which is not set", key="control.params")
    v = sc.voronoi
    _choice(s, "voronoi.model", v.model, CHOICES["voronoi.model"])
    n = sc.n_robots
    if len(v.comm_radius) not in (1, max(n, 1)):
        raise ConfigError(f"{s}: voronoi.comm_radius has {len(v.comm_radius)} values; give one, or one per robot ({n})", key=("voronoi.comm_radius", "robots.positions", "robots.count", "robots.layout"))
    for j, R in enumerate(v.comm_radius):
        _positive(s, f"voronoi.comm_radius[{j}]", R, finite=False)
    _int_range(s, "voronoi.max_overlap", v.max_overlap, 1)
    _int_range(s, "voronoi.max_neighbours", v.max_neighbours, 1)
    if n and sensor_count(sc) == 0 and c.mode != "uncontrolled":
        raise ConfigError(f"{s}: robots need sensors: set sensors.layout (or sensors.groups), or control.mode = 'uncontrolled'", key=("sensors.layout", "sensors.groups", "control.mode", "robots.positions", "robots.count", "robots.layout"))
    for i, ob in enumerate(sc.obstacles):
        k = f"obstacles.{i}"
        if not ob.waypoints:
            raise ConfigError(f"{s}: {k}.waypoints needs at least one point [[x, y], ...]", key=f"{k}.waypoints")
        for j, w in enumerate(ob.waypoints):
            _inside(s, f"{k}.waypoints[{j}]", w, sc)
        _positive(s, f"{k}.speed", ob.speed, allow_zero=True)
        _positive(s, f"{k}.radius", ob.radius, allow_zero=True)
    _positive(s, "avoidance.rho_0", sc.avoidance.rho_0)
    _positive(s, "avoidance.eta", sc.avoidance.eta, allow_zero=True)
    rd = sc.render
    _choice(s, "render.format", rd.format, CHOICES["render.format"])
    _int_range(s, "render.stride", rd.stride, 1)
    _int_range(s, "render.width", rd.width, 64, 16384, " pixels")
    _int_range(s, "render.height", rd.height, 64, 16384, " pixels")
    _int_range(s, "render.max_view", rd.max_view, 2, 16384, " nodes a side")
    _positive(s, "render.fps", rd.fps)
    if rd.fps > 100:
        raise ConfigError(f"{s}: render.fps = {rd.fps:g} must be <= 100 (a GIF times its frames in 10 ms units)",
                          key="render.fps")
    _positive(s, "render.vmax", rd.vmax, allow_zero=True)
    for j, t in enumerate(rd.snapshots):
        _positive(s, f"render.snapshots[{j}]", t, allow_zero=True)
    _choice(s, "render.view", rd.view, CHOICES["render.view"])
    if not (0 < rd.percentile <= 100):
        raise ConfigError(f"{s}: render.percentile = {rd.percentile:g} must be in (0, 100] (100 = the largest |rho|)",
                          key="render.percentile")
    if rd.window:
        w = rd.window
        if len(w) != 4 or not all(math.isfinite(v) for v in w):
            raise ConfigError(f"{s}: render.window must be four numbers [x0, x1, y0, y1], got {list(w)}",
                              key="render.window")
        if not (0 <= w[0] < w[1] <= sc.grid.Lx and 0 <= w[2] < w[3] <= sc.grid.Ly):
            raise ConfigError(f"{s}: render.window = {list(w)} must have 0 <= x0 < x1 <= {sc.grid.Lx:g} and "
                              f"0 <= y0 < y1 <= {sc.grid.Ly:g} (grid.Lx, grid.Ly)", key="render.window")
        if render_view(sc) != "field":
            raise ConfigError(f"{s}: render.window needs the field view: set render.view = 'field'",
                              key=("render.window", "render.view"))
    if rd.enabled and render_view(sc) == "field":  # (a run that draws nothing has no frame to fit)
        for k, v, lo in (("render.width", rd.width, FIELD_MIN_FRAME[0]), ("render.height", rd.height,
                                                                          FIELD_MIN_FRAME[1])):
            if v < lo:
                raise ConfigError(f"{s}: {k} = {v} is too small for the field view, whose bars and labels need "
                                  f"a frame of at least {FIELD_MIN_FRAME[0]} x {FIELD_MIN_FRAME[1]} pixels; set "
                                  f"{k} >= {lo}", key=k)
        w = tuple(rd.window) if rd.window else (0.0, sc.grid.Lx, 0.0, sc.grid.Ly)
        lay = FieldLayout(rd.width, rd.height, sc.grid.Lx, sc.grid.Ly, w)
        _, _, mw, mh, scale = lay.map_box
        if scale <= 0 or min(mw, mh) < MIN_MAP_PX:  # a window of an extreme shape
            # the side that sets the scale is the one to raise
            k = "render.width" if scale == lay.width_scale else "render.height"
            raise ConfigError(f"{s}: render.width x render.height = {rd.width} x {rd.height} leaves the field "
                              f"view's map {max(mw, 0)} x {max(mh, 0)} pixels (at least {MIN_MAP_PX} a side); "
                              f"raise {k}, or give render.window a shape nearer the frame's",
                              key=(k, "render.window") if rd.window else k)
    if not 2 <= rd.palette_colors <= 256:
        raise ConfigError(f"{s}: render.palette_colors must be in 2..256", key=f"render.palette_colors")
    _choice(s, "run.engine", sc.run.engine, CHOICES["run.engine"])
    _int_range(s, "run.fuse_substeps", sc.run.fuse_substeps, 1, 16)
    _int_range(s, "run.chunk_steps", sc.run.chunk_steps, 0, 10 ** 6, " (0 = automatic)")
    _int_range(s, "run.seed", sc.run.seed, 0, MAX_INDEX, " (Taichi's 32-bit seed)")
    _positive(s, "run.checkpoint_every", sc.run.checkpoint_every, allow_zero=True)


def to_dict(sc: Scenario) -> dict:
    """The config in full, as JSON-friendly data (inf becomes the string 'inf')."""
    def conv(x):
        if is_dataclass(x):
            return {f.name: conv(getattr(x, f.name)) for f in fields(x) if f.name != "overrides"}
        if isinstance(x, (tuple, list)):
            return [conv(v) for v in x]
        if isinstance(x, dict):
            return {k: conv(v) for k, v in x.items()}
        if isinstance(x, float) and not math.isfinite(x):
            return str(x)
        return x
    return conv(sc)


__all__ = ["Scenario", "ConfigError", "ConfigWarning", "no_effect", "load", "from_dict", "validate", "to_dict", "apply_override", "naming_overrides",
           "schema_type"]
