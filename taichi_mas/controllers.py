"""Control laws of the user's own (docs/model.md §14).

``control.controller = "module.path:Class"`` or ``"path/to/file.py:Class"``
(a path relative to the config's folder) names a class; it is built once per
batch with the keys of ``[control.params]`` as keyword arguments and sees the
whole batch at once, as NumPy arrays, through an :class:`Observation`:

    update(self, obs) -> dict      at every control update: {"target": (B, R, 2)}
                                   and optionally {"release": (B, R)}, held until the next update,
                                   and {"sensor_target": (S, 2)} for sensors it steers
    release(self, obs) -> (B, R)   optional: every control step from t_react on
    reset(self, obs)               optional: once, before the first step

A :class:`Hook` calls them between the cell update and the row of a step
(docs/model.md §11, between items 2 and 3), so the robots steer to the
targets and release the rates in that same step, as they would the built-in
law's. Python is called once per update (and per step for ``release``) for
the whole batch, never per member or robot.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import importlib.util
import json
import pickle
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import fields
from .engine import set_own_release
from .errors import CheckpointError, ConfigError, SimulationError
from .layouts import sensor_positions
from .mobile import positions, set_targets, steered


@dataclass(frozen=True)
class Observation:
    """What a controller sees at control step ``step`` (t = step * dt).
    B members, S sensors, R robots; arrays are fresh copies, safe to keep."""

    t: float
    step: int
    dt: float
    domain: tuple[float, float]  # (Lx, Ly): targets must lie in [0, Lx] x [0, Ly]
    sensor_xy: np.ndarray  # (S, 2) sensor positions at this step (shared by the batch; moving ones move)
    readings: np.ndarray  # (B, S) this step's readings (noise included), f64
    robot_xy: np.ndarray  # (B, R, 2) robot positions
    robot_v: np.ndarray  # (B, R, 2) robot velocities
    labels: np.ndarray  # (B, S) int: each sensor's exact Voronoi cell (nearest robot) as of the last update;
    # -1 before the member's first update (no sensor is in a cell yet: the built-in law releases nothing then)
    cells: np.ndarray | None  # Gabriel cells only: (B, S, max_overlap) robots whose cell holds the sensor, -1 after
    due: np.ndarray  # (B,) bool: members whose control update is at this step
    active: np.ndarray  # (B,) bool: members past t_react (robots move and release)
    K_c: np.ndarray  # (B,) control.K_c of each member
    safe_band: np.ndarray  # (B, 2) sensors.safe_min, sensors.safe_max of each member
    sensor_steered: np.ndarray  # (S,) bool: the sensors whose sensor_target update() sets (steer = "controller")


class ControllerError(SimulationError):
    """A controller that failed at run time: the message names it, the
    member, the time and the array (the command prints it in one line)."""


def _config_dir(sc) -> Path:
    src = sc.source_file
    return Path(src).parent if src and not src.startswith("<") else Path.cwd()


def _is_file(mod_name: str) -> bool:
    return mod_name.endswith(".py") or "/" in mod_name or "\\" in mod_name


def _where(sc) -> str:
    return f"{sc.source_file or '<config>'}: control.controller = {sc.control.controller!r}"


def _source_path(sc) -> Path:
    """The file of a 'path/to/file.py:Class' controller: the run folder's kept
    copy where one is in use (kept_source), else the path looked up in
    the config's folder, then in the current one."""
    spec = sc.control.controller
    if spec in _KEPT:
        return _KEPT[spec]
    path = Path(spec.split(":")[0])
    tried = [path] if path.is_absolute() else [_config_dir(sc) / path, Path.cwd() / path]
    found = next((p for p in tried if p.is_file()), None)
    if found is None:
        raise ConfigError(f"{_where(sc)}: no file {' or '.join(map(str, dict.fromkeys(tried)))} (a relative path is "
                          "looked up in the config's folder, then in the current one)", key="control.controller")
    return found


# --- the run folder's copy of a controller file ------------------------------------
# A run of a file controller keeps a copy of the file in its folder, with its
# SHA-256, so that --resume of the folder works from any folder and with the
# source the run used, even after the original moved or changed (plot and
# compare read only the folder's files: they need no controller).
KEPT = "controller"  # the copy is OUT/controller/<file name>, described by OUT/controller/source.json
_KEPT: dict[str, Path] = {}  # control.controller -> the kept copy, within kept_source() only


def keep_source(sc, out: Path) -> None:
    """Copy sc's controller file (if it names one) into out/controller/."""
    spec = sc.control.controller
    if not spec or not _is_file(spec.split(":")[0]):
        return
    path = _source_path(sc)
    d = Path(out) / KEPT
    if path.resolve() == (d / path.name).resolve():  # a resumed run: the copy and its record stay as they are
        return
    data = path.read_bytes()
    d.mkdir(parents=True, exist_ok=True)
    (d / path.name).write_bytes(data)
    (d / "source.json").write_text(json.dumps({"controller": spec, "file": path.name, "from": str(path.resolve()),
                                               "sha256": hashlib.sha256(data).hexdigest()}, indent=1) + "\n")


@contextlib.contextmanager
def kept_source(run_dir: Path):
    """Within it, the controller of the run in run_dir loads from the copy
    the run kept (keep_source), once its SHA-256 is checked: a copy changed
    or missing since the run is refused in one line."""
    manifest = Path(run_dir) / KEPT / "source.json"
    if not manifest.is_file():
        yield
        return
    try:
        info = json.loads(manifest.read_text())
        spec, copy, sha = info["controller"], manifest.parent / info["file"], info["sha256"]
    except (ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"{manifest}: not a record of the controller's copy ({type(e).__name__}: {_one_line(e)}); "
                          "run the config again", key="control.controller") from None
    if not copy.is_file() or hashlib.sha256(copy.read_bytes()).hexdigest() != sha:
        raise ConfigError(f"{copy}: {'missing' if not copy.is_file() else 'changed since the run'} (its SHA-256 is in "
                          f"{manifest}); put back the file the run used (it was copied from {info.get('from')}) or "
                          "run the config again", key="control.controller")
    _KEPT[spec] = copy.resolve()
    try:
        yield
    finally:
        _KEPT.pop(spec, None)


def load_class(sc):
    """The class control.controller names; ConfigError naming the key if it cannot be had."""
    spec = sc.control.controller
    where = _where(sc)
    if spec.count(":") != 1 or not all(spec.split(":")):
        raise ConfigError(f"{where} must be 'module.path:Class' or 'path/to/file.py:Class'",
                          key="control.controller")
    mod_name, cls_name = spec.split(":")
    if _is_file(mod_name):
        path = _source_path(sc)
        # a name from the source itself, the same in every process and for the
        # run folder's copy, so that a pickled controller loads on --resume
        name = "taichi_mas_controller_" + hashlib.sha1(path.read_bytes()).hexdigest()[:16]
        module = sys.modules.get(name)
        if module is None:
            try:
                ispec = importlib.util.spec_from_file_location(name, path)
                module = importlib.util.module_from_spec(ispec)
                ispec.loader.exec_module(module)
            except Exception as e:  # the user's file: say what it raised, in one line
                raise ConfigError(f"{where}: importing {path} raised {type(e).__name__}: {_one_line(e)}",
                                  key="control.controller") from None
            sys.modules[name] = module  # only once it imported whole (pickling a controller needs it there)
    else:
        try:
            module = importlib.import_module(mod_name)
        except Exception as e:
            raise ConfigError(f"{where}: importing {mod_name} raised {type(e).__name__}: {_one_line(e)}",
                              key="control.controller") from None
    cls = getattr(module, cls_name, None)
    if not isinstance(cls, type):
        raise ConfigError(f"{where}: {mod_name} has no class {cls_name}", key="control.controller")
    if not callable(getattr(cls, "update", None)):
        raise ConfigError(f"{where}: {cls_name} has no update(self, obs) method", key="control.controller")
    return cls


def build(sc):
    """The controller of a batch: its class called with [control.params]."""
    cls = load_class(sc)
    try:
        return cls(**sc.control.params)
    except Exception as e:
        raise ConfigError(f"{sc.source_file or '<config>'}: control.params: {cls.__name__}(**params) raised "
                          f"{type(e).__name__}: {_one_line(e)}", key="control.params") from None


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or "(no message)"


class Hook:
    """Calls a batch's controller at its steps and writes what it returns
    into the State (the robots' targets, st.centroid; the release rates,
    st.release, with ipar.own_release telling the kernels to keep them)."""

    def __init__(self, sim):
        self.sim = sim
        scs = sim.scenarios
        sc = scs[0]
        self.spec = sc.control.controller
        self.name = f"controller {self.spec}"
        self.obj = build(sc)
        self.has_release = callable(getattr(self.obj, "release", None))
        self.react = np.array([s.react_step for s in scs], dtype=np.int64)
        self.period = sc.period_steps  # shared by a batch (simulation.BATCH_RULE)
        self.dt = sc.time.dt
        self.domain = (sc.grid.Lx, sc.grid.Ly)
        self.K_c = np.array([s.control.K_c for s in scs])
        self.band = np.array([[s.sensors.safe_min, s.sensors.safe_max] for s in scs])

        self.sensor_xy = np.array(sensor_positions(sc), dtype=np.float64).reshape(-1, 2)  # the batch's (BATCH_RULE)
        self.moving = sim.shape.moving_sensors

        self.steered = steered(sc)
        self.held = None  # (B, R) release rates from update, until the next one
        self.last = None  # (step, target, release, sensor target; each or None): what step `step` wrote
        self.started = False
        self.cells = None  # (labels, Gabriel cells) as of the last update: they change only then
        self.updated = np.zeros(len(scs), dtype=bool)  # members that have had a cell update
        self._owned = None  # what ipar.own_release holds, once this hook set it

    def restart(self) -> None:
        """A run from t = 0 again (Simulation.reset): a fresh controller, nothing held."""
        if self.started or self.last is not None:
            self.obj = build(self.sim.scenarios[0])
            self.has_release = callable(getattr(self.obj, "release", None))
        self.held = self.last = self.cells = None
        self.updated = np.zeros_like(self.updated)
        self.started = False
        self._owned = None  # the upload set ipar.own_release back to 0

    # --- what the controller sees --------------------------------------------------
    def observation(self, st, n: int) -> Observation:
        sim = self.sim
        S, R = sim.shape.n_sensors, sim.shape.n_robots
        due, active = self._due(n), n >= self.react
        if self.cells is None or due.any():  # read back only where an update may have changed them
            self.updated |= due
            cells = None
            if sim.shape.gabriel:
                member = fields.to_numpy(st.member)[:, :S]
                count = fields.to_numpy(st.n_member)[:, :S]
                cells = np.where(np.arange(member.shape[2])[None, None, :] < count[:, :, None], member, -1)
                cells[~self.updated] = -1
            labels = fields.to_numpy(st.label)[:, :S].astype(np.int64)
            labels[~self.updated] = -1  # the kernels' lists hold no sensor before a member's first update
            self.cells = (labels, cells)
        labels, cells = self.cells
        return Observation(
            t=n * self.dt, step=n, dt=self.dt, domain=self.domain,
            sensor_xy=self._sensors(st) if self.moving else self.sensor_xy.copy(),
            readings=fields.to_numpy(st.reading)[:, :S].astype(np.float64),
            robot_xy=fields.to_numpy(st.pos)[:, :R], robot_v=fields.to_numpy(st.vel)[:, :R],
            labels=labels.copy(), cells=None if cells is None else cells.copy(), due=due, active=active,
            K_c=self.K_c.copy(), safe_band=self.band.copy(), sensor_steered=self.steered.copy())

    @staticmethod
    def _sensors(st) -> np.ndarray:
        return positions(st)

    def _due(self, n: int) -> np.ndarray:
        """The members whose cell update is at step n: the built-in law's rule
        (engine.control_due), so the labels the observation holds are fresh."""
        return (n >= self.react) & (n % self.period == 0)

    # --- the calls ---------------------------------------------------------------
    def warm_up(self, st) -> None:
        """Compile the read-backs and writes of an update (the observation;
        targets, rates, the sensors' targets) without calling the controller.
        Simulation.reset after the warm-up undoes what this wrote (restart)."""
        self.observation(st, -1)
        fields.from_numpy(st.centroid, fields.to_numpy(st.centroid))
        fields.from_numpy(st.release, fields.to_numpy(st.release))
        self._own_release(st, True)
        self._own_release(st, False)
        if self.steered.any():
            set_targets(st, positions(st))

    def control(self, st, n: int) -> None:
        """At step n, after the cell update: update where due, release where active."""
        if n < 0:
            return
        if self.last is not None and self.last[0] == n:  # this step again (observe, then advance)
            self._write(st, n, *self.last[1:])
            return
        due, active = self._due(n), n >= self.react
        obs = None
        if not self.started:
            self.started = True
            if callable(getattr(self.obj, "reset", None)):
                obs = self.observation(st, n)
                self._call("reset", obs, n)
        target = release = sensors = None
        if due.any():
            obs = obs or self.observation(st, n)
            out = self._call("update", obs, n)
            if not isinstance(out, dict) or "target" not in out:
                got = f"a dict with keys {sorted(map(str, out))}" if isinstance(out, dict) else type(out).__name__
                raise ControllerError(f"{self.name}: update() at t = {n * self.dt:g} s (step {n}) returned {got}, "
                                      "not a dict with a 'target' (B, R, 2) array")
            target = self._check(out["target"], "target", n, due)
            if "release" in out and not self.has_release:
                new = self._check(out["release"], "release", n, due)
                held = np.zeros_like(new) if self.held is None else self.held.copy()
                held[due] = new[due]  # a member not due keeps its own until its next update
                self.held = held
            if "sensor_target" in out:
                sensors = self._sensor_target(out["sensor_target"], n)
        if active.any() and (self.has_release or self.held is not None):
            if self.has_release:
                obs = obs or self.observation(st, n)
                release = self._check(self._call("release", obs, n), "release", n, active)
            else:
                release = self.held
            release = np.where(active[:, None], release, 0.0)
        self.last = (n, target, release, sensors)
        self._write(st, n, target, release, sensors)

    def _call(self, what: str, obs: Observation, n: int):
        try:
            return getattr(self.obj, what)(obs)
        except Exception as e:
            raise ControllerError(f"{self.name}: {what}() raised {type(e).__name__} at t = {n * self.dt:g} s "
                                  f"(step {n}): {_one_line(e)}") from None

    def _check(self, a, what: str, n: int, rows: np.ndarray) -> np.ndarray:
        """The array a controller returned: its shape, finite, targets inside
        the domain, rates >= 0; only the members in `rows` are checked (the
        others' values are not used)."""
        B, R = self.sim.shape.B, self.sim.shape.n_robots
        shape = (B, R, 2) if what == "target" else (B, R)
        at = f"{self.name}: at t = {n * self.dt:g} s (step {n})"
        try:
            arr = np.asarray(a, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ControllerError(f"{at}, {what} is not an array of numbers ({_one_line(e)})") from None
        if arr.shape != shape:
            raise ControllerError(f"{at}, {what} has shape {arr.shape}; expected {shape} "
                                  f"({'B, R, 2' if what == 'target' else 'B, R'}: members, robots"
                                  f"{', x and y' if what == 'target' else ''})")
        used = arr[rows]  # the whole batch at once; member by member below only to say where it went wrong
        if np.isfinite(used).all():
            if what != "target" and (used >= 0).all():
                return arr
            Lx, Ly = self.domain
            if what == "target" and ((used >= 0).all() and (used[..., 0] <= Lx).all() and (used[..., 1] <= Ly).all()):
                return arr
        for b in np.flatnonzero(rows):
            bad = ~np.isfinite(arr[b])
            if bad.any():
                r = int(np.argwhere(bad)[0][0])
                v = f"({arr[b, r, 0]:g}, {arr[b, r, 1]:g})" if what == "target" else f"{arr[b, r]:g}"
                raise ControllerError(f"{at}, member {b}: {what} of robot {r + 1} = {v} is not finite")
            if what == "target":
                Lx, Ly = self.domain
                out = (arr[b, :, 0] < 0) | (arr[b, :, 0] > Lx) | (arr[b, :, 1] < 0) | (arr[b, :, 1] > Ly)
                if out.any():
                    r = int(np.flatnonzero(out)[0])
                    raise ControllerError(f"{at}, member {b}: target of robot {r + 1} = ({arr[b, r, 0]:g}, "
                                          f"{arr[b, r, 1]:g}) lies outside the domain [0, {Lx:g}] x [0, {Ly:g}]")
            elif (arr[b] < 0).any():
                r = int(np.flatnonzero(arr[b] < 0)[0])
                raise ControllerError(f"{at}, member {b}: release of robot {r + 1} = {arr[b, r]:g} is negative "
                                      "(a robot releases neutraliser at a rate >= 0)")
        return arr

    def _sensor_target(self, a, n: int) -> np.ndarray:
        """update()'s sensor_target: (S, 2), finite and inside the domain where steered."""
        at = f"{self.name}: at t = {n * self.dt:g} s (step {n})"
        S = len(self.steered)
        if not self.steered.any():
            raise ControllerError(f"{at}, update() returned a sensor_target, and no sensor group has steer = "
                                  "'controller' ([[sensors.groups]], docs/model.md §5.1)")
        try:
            arr = np.asarray(a, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ControllerError(f"{at}, sensor_target is not an array of numbers ({_one_line(e)})") from None
        if arr.shape != (S, 2):
            raise ControllerError(f"{at}, sensor_target has shape {arr.shape}; expected {(S, 2)} (sensors, x and y; "
                                  "the rows of sensors not steered are not read)")
        Lx, Ly = self.domain
        for s in np.flatnonzero(self.steered):
            x, y = arr[s]
            if not (np.isfinite(x) and np.isfinite(y)):
                raise ControllerError(f"{at}, sensor_target row {s} (sensor {s} from 0, steered) = ({x:g}, {y:g}) is not finite")
            if not (0 <= x <= Lx and 0 <= y <= Ly):
                raise ControllerError(f"{at}, sensor_target row {s} (sensor {s} from 0, steered) = ({x:g}, {y:g}) lies outside the domain "
                                      f"[0, {Lx:g}] x [0, {Ly:g}]")
        return arr

    def _write(self, st, n: int, target, release, sensors=None) -> None:
        due = self._due(n)
        R = self.sim.shape.n_robots
        if target is not None:
            # the members not due keep their targets: read back only when there are such members
            c = np.zeros(st.centroid.shape) if due.all() else fields.to_numpy(st.centroid)
            c[due, :R] = target[due]
            fields.from_numpy(st.centroid, c)
        if release is not None:
            u = np.zeros(st.release.shape)  # every member's rates (0 where not active); the rest is padding
            u[:, :R] = release
            fields.from_numpy(st.release, u)
            self._own_release(st, True)
        if sensors is not None:
            set_targets(st, sensors)

    def _own_release(self, st, on: bool) -> None:
        if self._owned != on:
            set_own_release(st, 1 if on else 0)
            self._owned = on

    # --- checkpoints ---------------------------------------------------------------
    def state(self) -> bytes:
        """The controller and what the hook holds, for a checkpoint: the
        controller object is pickled whole (a controller that cannot be
        pickled cannot be checkpointed, and the save says so)."""
        try:
            return pickle.dumps({"obj": self.obj, "held": self.held, "last": self.last, "started": self.started,
                                 "updated": self.updated})
        except Exception as e:
            raise ControllerError(f"{self.name} cannot be saved in a checkpoint: pickling it raised "
                                  f"{type(e).__name__}: {_one_line(e)}; make its state picklable, or set "
                                  "run.checkpoint_every = 0") from None

    def restore(self, blob: bytes, st) -> None:
        try:
            d = pickle.loads(blob)
        except Exception as e:
            raise CheckpointError(f"the checkpoint's {self.name} does not load here ({type(e).__name__}: "
                                  f"{_one_line(e)}); is its file where it was? Else run the config again "
                                  "with --discard-checkpoint instead of --resume") from None
        self.obj, self.held, self.last, self.started = d["obj"], d["held"], d["last"], d["started"]
        self.updated = d["updated"]
        self.has_release = callable(getattr(self.obj, "release", None))
        self.cells = None  # read back from the restored fields at the next call
        self._owned = None
        self._own_release(st, self.has_release or self.held is not None)
