"""Checkpoints: a run's whole state on disk, so that an interrupted run
resumes and ends as if it had never stopped (the same series.csv,
summary.json numbers and GIF, bit for bit).

What is saved (``DIR/checkpoint.pkl``):

- every Taichi field that outlives a step: the State's plain info and state
  fields (state.saved_specs: the field at both parities, robots, cells and
  their lists, the ledger's books), the parallel driver's tile lists
  (binning) and the GPU driver's sorted cell lists (each driver's
  checkpoint_fields); not the scratch, which a step writes before it reads
  it, nor the per-member parameter structs, which come from the config again;
- the Simulation's step, parity and rows so far; the sensor noise needs no
  state (a hash of seed, step and sensor);
- the trackers' state: the snapshots so far, the animation's frames so far;
- the config in full, the precision, the arch and the package version.

The file is a header line (JSON: format, digest, what wrote it) and a
pickled payload whose SHA-256 the header holds; a truncated or altered file
fails the digest and is refused before anything is loaded. It is written to
a temporary file in the same folder, flushed to disk and renamed over the
old one, so a crash while writing leaves the previous checkpoint whole.
Pickle runs code on load: a checkpoint is trusted data, so resume only
checkpoints you wrote.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import signal
import time
import warnings
from pathlib import Path

import numpy as np

from . import __version__, fields, interrupt
from .errors import CheckpointError
from .runtime import current
from .trackers import Tracker


FORMAT = 3  # the layout of the payload; a change refuses older checkpoints (3: a file controller's
# module is named by its source's hash, controllers.load_class)
NAME = "checkpoint.pkl"
MAGIC = "taichi-mas checkpoint"


def path_in(out: Path) -> Path:
    return Path(out) / NAME


def config_digest(config: dict) -> str:
    """The config's identity: its full echo (config.to_dict) without the path it was read from."""
    c = {k: v for k, v in config.items() if k != "source_file"}
    return hashlib.sha256(json.dumps(c, sort_keys=True).encode()).hexdigest()


# --- the fields ------------------------------------------------------------------------------

def state_fields(sim) -> dict:
    """Every field of sim that a later step reads: the State's plain fields
    but its scratch (state.SCRATCH, rewritten within each step), and the
    driver's own (its checkpoint_fields: binning's lists, the GPU driver's sorts)."""
    kept = sim.st.saved_fields()
    return {**{f"st.{k}": kept[k] for k in sorted(kept)}, **sim.driver.checkpoint_fields()}


def _read(f) -> np.ndarray:
    return fields.to_numpy(f)  # past a Vulkan dispatch, in chunks


def _write(f, a: np.ndarray) -> None:
    fields.from_numpy(f, a)


# --- saving ----------------------------------------------------------------------------------

def save(path: Path, sim, trackers, extra: dict) -> float:
    """Write sim's state and the trackers' to path, atomically; returns the seconds it took."""
    t0 = time.perf_counter()
    arrays = {name: _read(f) for name, f in state_fields(sim).items()}
    payload = {
        "n": sim.n, "parity": sim.parity, "rows": [r.copy() for r in sim.rows],
        "wall_time_s": sim.wall_time_s, "fields": arrays,
        "controller": sim.driver.hook.state() if sim.driver.hook else None,
        "trackers": {type(tr).__name__: tr.checkpoint_state() for tr in trackers
                     if hasattr(tr, "checkpoint_state")},
        **extra,
    }
    body = pickle.dumps(payload, protocol=5)
    header = {"magic": MAGIC, "format": FORMAT, "version": __version__, "sha256": hashlib.sha256(body).hexdigest(),
              "bytes": len(body), "step": sim.n, "steps": sim.n_total, "config_sha256": extra["config_sha256"]}
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write((json.dumps(header) + "\n").encode())
        fh.write(body)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return time.perf_counter() - t0


# --- loading ---------------------------------------------------------------------------------

def header(path: Path) -> dict | None:
    """The header line of the checkpoint at path (its step and steps), None
    where it cannot be read or is not a checkpoint's."""
    try:
        with open(path, "rb") as fh:
            head = json.loads(fh.readline())
    except (OSError, ValueError):
        return None
    return head if isinstance(head, dict) and head.get("magic") == MAGIC else None


def refuse_unfinished(out: Path) -> None:
    """Refuse to start a run in a folder that holds an unfinished run's
    checkpoint, which the new run would delete: CheckpointError naming
    --resume and --discard-checkpoint."""
    path = path_in(out)
    if not path.exists():
        return
    head = header(path)
    at = f" (step {head['step']:,} of {head['steps']:,})" if head and "step" in head and "steps" in head else ""
    raise CheckpointError(f"--out {out} holds an unfinished run's checkpoint{at}: go on with it "
                          f"(taichi-mas run --resume {out}), or start again and delete it with --discard-checkpoint")


def read(path: Path) -> dict:
    """The payload of the checkpoint at path, checked whole; CheckpointError otherwise."""
    path = Path(path)
    fix = f"run the config again instead (taichi-mas run CONFIG --out {path.parent} --discard-checkpoint)"
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read the checkpoint ({e.strerror}); {fix}") from None
    head, sep, body = raw.partition(b"\n")
    try:
        header = json.loads(head) if sep else None
    except ValueError:
        header = None
    if not isinstance(header, dict) or header.get("magic") != MAGIC:
        raise CheckpointError(f"{path}: not a taichi-mas checkpoint; {fix}")
    if header.get("format") != FORMAT:
        raise CheckpointError(f"{path}: written with checkpoint format {header.get('format')} (taichi-mas "
                              f"{header.get('version')}), this taichi-mas reads format {FORMAT}; {fix}")
    if len(body) != header.get("bytes") or hashlib.sha256(body).hexdigest() != header.get("sha256"):
        raise CheckpointError(f"{path}: truncated or damaged ({len(body):,} of the {header.get('bytes', 0):,} bytes "
                              f"after its header, or their digest differs); nothing was loaded; {fix}")
    if header.get("version") != __version__:
        raise CheckpointError(f"{path}: written by taichi-mas {header.get('version')}, this is {__version__}, "
                              f"whose numbers may differ; {fix}")
    return pickle.loads(body)


def restore(sim, trackers, payload: dict) -> None:
    """Put the payload's state into sim (which compiled its kernels when it
    was built) and into the trackers (initialized first)."""
    where = payload.get("path", "the checkpoint")
    ran = (payload["ran_on"], payload["engine"])
    here = (current().arch, sim.engine)
    if ran != here:
        raise CheckpointError(f"{where}: the run ran on {ran[0]} with the {ran[1]} driver, and would go on here "
                              f"on {here[0]} with the {here[1]} driver, which rounds differently; resume it where "
                              "it ran (the same --arch and run.engine), or run the config again with "
                              "--discard-checkpoint instead of --resume")
    arrays = payload["fields"]
    sim.driver.before_restore(arrays)
    have = state_fields(sim)
    if set(have) != set(arrays):
        raise CheckpointError(f"{where}: its fields ({len(arrays)}) are not this version's state layout "
                              f"({len(have)}); run the config again with --discard-checkpoint instead of --resume")
    for name, f in have.items():
        if tuple(f.shape) != arrays[name].shape:
            raise CheckpointError(f"{where}: field {name} is {arrays[name].shape} there and {tuple(f.shape)} "
                                  "here: another state layout; run the config again with --discard-checkpoint "
                                  "instead of --resume")
    for name, f in have.items():
        _write(f, arrays[name])
    sim.n, sim.parity = payload["n"], payload["parity"]
    sim.rows = list(payload["rows"])
    sim.wall_time_s = payload["wall_time_s"]
    if payload.get("controller") is not None:
        sim.driver.hook.restore(payload["controller"], sim.st)
    states = payload["trackers"]
    for tr in trackers:
        if hasattr(tr, "restore_state") and type(tr).__name__ in states:
            tr.restore_state(states[type(tr).__name__])


# --- the tracker that saves ------------------------------------------------------------------

class Interrupted(Exception):
    """The run stopped on SIGINT or SIGTERM after saving its checkpoint."""

    def __init__(self, signum: int, path: Path, n: int, n_total: int, t: float):
        self.signum, self.path, self.n, self.n_total, self.t = signum, path, n, n_total, t
        super().__init__(f"interrupted ({signal.Signals(signum).name}) at step {n:,} of {n_total:,} "
                         f"(t = {t:g} s); saved {path}; resume with: taichi-mas run --resume {path.parent.resolve()}")


class Checkpointer(Tracker):
    """Saves a checkpoint every ``every`` seconds of wall time (0: never) and
    when SIGINT or SIGTERM arrives, at the next of its stops (20 a run, 100
    for a long one) or another tracker's, after the other trackers have
    handled it; then, on a signal, raises Interrupted."""

    def __init__(self, out: Path, every: float, trackers: list, extra: dict, n_updates: int = 20,
                 clock=time.monotonic, saved_n: int | None = None):
        """n_updates: its stops a run, at the progress bar's steps
        (trackers.update_count), so that in a terminal it adds none; a stop
        ends a kernel launch, so a stop every few steps would slow a small
        grid several times over."""
        self.path = path_in(out)
        self.n_updates = n_updates
        self.every = every
        self.trackers = trackers  # whose state goes into the checkpoint
        self.extra = extra
        self.clock = clock
        self.signum = 0
        self.saves = []  # seconds each save took
        self._last = None
        self._old = {}
        self.saved_n = saved_n  # the step of the checkpoint on disk (a resumed run's), None before a save

    def stops(self, n_total: int):
        k = max(1, n_total // self.n_updates)
        return range(k, n_total + 1, k)

    def initialize(self, sim) -> None:
        interrupt.check("before the first step; " + self.what_is_saved())  # one during the set-up
        self._last = self.clock()
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[s] = signal.signal(s, self._on_signal)
            except ValueError:  # not the main thread: no handlers, periodic saves only
                pass

    def _on_signal(self, signum, frame) -> None:
        interrupt.note(signum)  # the exit code says which
        if self.signum:  # a second one: stop at once, saving nothing more
            self._restore_handlers()
            raise KeyboardInterrupt(f"interrupted again ({signal.Signals(signum).name}): stopped at once; "
                                    + self.what_is_saved())
        self.signum = signum

    def _restore_handlers(self) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
        self._old = {}

    def handle(self, sim) -> None:
        finished = sim.n >= sim.n_total
        due = not finished and self.every > 0 and self.clock() - self._last >= self.every
        if self.signum:
            try:  # a second signal now stops the save (the last checkpoint stays whole) and says what is left
                self._save(sim)
            except (CheckpointError, OSError) as e:
                raise CheckpointError(f"interrupted at step {sim.n:,} of {sim.n_total:,}, but no checkpoint could "
                                      f"be saved ({e}); nothing is left to resume") from None
            finally:
                self.release()
            raise Interrupted(self.signum, self.path, sim.n, sim.n_total, sim.t)
        if due:
            try:
                self._save(sim)
            except (CheckpointError, OSError) as e:  # the run goes on; the next periodic saves are off
                warnings.warn(f"checkpoints are off for the rest of this run: {e}")
                self.every = 0.0
        if finished:  # the steps are done: a signal while the files are written stops the program as usual
            self.release()

    def _save(self, sim) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.saves.append(save(self.path, sim, self.trackers, self.extra))
            self.saved_n = sim.n
        except BaseException:
            self.path.with_name(self.path.name + ".tmp").unlink(missing_ok=True)
            raise
        self._last = self.clock()

    def what_is_saved(self) -> str:
        """The checkpoint left on disk, in words, with the command that goes on from it."""
        if self.saved_n is None or not self.path.exists():
            return "nothing was saved"
        return (f"{self.path} holds the run at step {self.saved_n:,}; resume with: taichi-mas run --resume "
                f"{self.path.parent.resolve()}")

    def release(self) -> None:
        """Give SIGINT and SIGTERM back to whoever had them."""
        self._restore_handlers()

    def finalize(self, sim) -> None:
        self.release()

    def done(self) -> None:
        """The run's files are written: the checkpoint has nothing left to resume."""
        self.path.unlink(missing_ok=True)
