"""What a run needs, from its config alone, before anything is allocated.

:func:`estimate` adds up the memory a run holds at its peak (the Taichi fields
of the batch, the Lloyd step's tiles, the temporal-blocking rings, the rows
kept on the host, the snapshots, the animation's buffers, the set-up's host
copies and the process itself) and the work (node-updates), without building
a sensor, a robot or a field: counts come from the config by arithmetic. The
fields are sized by the same table that allocates them
(:meth:`simulation.State.specs`). `check` prints it; `run`, `paper`, `sweep`
(all batches) and every :class:`simulation.Simulation` refuse a run that
cannot fit, before the first allocation; `run`, `paper` and `sweep` warn
about one that will take very long.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

from . import drivers, engine as eng
from .config import MAX_INDEX, Scenario, naming_overrides
from .errors import BudgetError
from .layouts import sensor_count
from .render.animation import BUFFER_BYTES
from .render.raster import view_size
from .runtime import _device_name
from .fields import spec_bytes
from .state import State, saved_specs, sized_shape


REAL_BYTES = {"f32": 4, "f64": 8}
# the animation's kernels, Pillow and matplotlib: a paper run with the GIF
# peaked 174 MiB above one without; its buffers are counted apart
RENDER_PROCESS_BYTES = 100 * 2 ** 20
# node-updates/s assumed where `taichi-mas bench` has not measured this
# machine (the CPU rates it measured on two cores: 1.2-2.4 G f32, 0.6-1.2 G f64)
DEFAULT_RATE = {"f32": 1.0e9, "f64": 0.5e9}
LONG_RUN_S = 600.0  # a run estimated to take longer is started with a warning
RESULTS = Path(__file__).resolve().parent.parent / "benchmarks" / "results.json"  # a checkout's
if not RESULTS.exists():  # an installed wheel's copy
    RESULTS = Path(__file__).resolve().parent / "benchmarks" / "results.json"


@dataclass(frozen=True)
class Budget:
    where: str  # the config file (or name) the message names
    parts: dict  # bytes, by what holds them
    available: int | None  # bytes this process may still use, None when unknown
    available_what: str
    node_updates: float
    steps: int
    substeps: int
    nodes: int
    members: int
    precision: str
    shape: object  # the simulation.Shape the fields are sized by (sensor flags left False)
    engine: str  # the driver, whose scratch the fields include (one State per shape and driver)
    rate: float  # node-updates/s used for the estimate
    rate_what: str
    notes: list = field(default_factory=list)

    @property
    def total(self) -> int:
        return sum(self.parts.values())

    @property
    def seconds(self) -> float:
        return self.node_updates / self.rate

    def _largest(self) -> str:
        top = sorted(self.parts.items(), key=lambda kv: -kv[1])
        return ", ".join(f"{k} {size_text(v)}" for k, v in top if v >= 0.005 * self.total)

    def describe(self) -> str:
        """Two lines for `taichi-mas check`."""
        avail = f" of {size_text(self.available)} {self.available_what}" if self.available is not None else ""
        return (f"memory  about {size_text(self.total)} in {self.precision}{avail} ({self._largest()})\n"
                f"work    {self.node_updates:.3g} node-updates ({self.members} member(s) x {self.nodes:,} nodes "
                f"x {self.steps:,} steps x {self.substeps} substep(s)), about {_duration(self.seconds)} at "
                f"{self.rate / 1e9:.2g} G node-updates/s ({self.rate_what})")

    def without(self, *names: str) -> "Budget":
        """This budget less some parts (those already resident in this process)."""
        return replace(self, parts={k: v for k, v in self.parts.items() if k not in names})

    def refuse_if_too_big(self) -> "Budget":
        if self.available is not None and self.total > self.available:
            big = max(self.parts.items(), key=lambda kv: kv[1])[0]
            raise BudgetError(
                f"{self.where}: this run needs about {size_text(self.total)} of memory in {self.precision} "
                f"({self.nodes:,} nodes: {self._largest()}), {self.available_what} has {size_text(self.available)}; "
                f"{FIXES.get(big, FIXES['fields'])}")
        return self

    def warning(self) -> str | None:
        """The warning for a very long run (None if it is not)."""
        if self.seconds <= LONG_RUN_S:
            return None
        return (f"{self.where}: this run is estimated to take about {_duration(self.seconds)} "
                f"({self.node_updates:.3g} node-updates at {self.rate / 1e9:.2g} G/s, {self.rate_what}); "
                "`taichi-mas check` shows the budget, and a coarser grid or a shorter time.T shortens it")


FIXES = {
    "fields": "use a coarser grid (grid.nx, grid.ny), fewer sensors, fewer members per batch (sweep --batch), "
              "or --precision f32 (half the field)",
    "rows kept": "the series keeps 8 bytes per column per step: shorten time.T, use fewer robots, or a larger time.dt",
    "snapshots": "each snapshot keeps the whole field: list fewer times in render.snapshots (or none: [])",
    "animation": "use --no-render, a larger render.stride, or a smaller render.width/render.height",
    "tiles": "use fewer sensors (sensors.nx, sensors.ny, sensors.stride) or fewer robots",
    "blocking rings": "set run.fuse_substeps = 1 (one pass per substep), or use a coarser grid",
    "set-up": "use a smaller initial.path array (it is the grid's size) or a coarser grid",
}


def combine(budgets: list[Budget]) -> Budget:
    """One process running these batches one after another (a sweep, the
    paper's four runs): the fields of every distinct shape stay allocated
    (one State per shape), every other part is needed once, at its largest."""
    first = budgets[0]
    shapes = {}
    for b in budgets:
        shapes.setdefault((b.shape, b.engine), b.parts["fields"])
    keys = {k for b in budgets for k in b.parts}
    parts = {k: max(b.parts.get(k, 0) for b in budgets) for k in keys}
    parts["fields"] = sum(shapes.values())
    return replace(first, parts=parts, node_updates=sum(b.node_updates for b in budgets),
                   members=sum(b.members for b in budgets))


FIXES_32 = {
    "rho": "use a coarser grid or fewer members per batch (sweep --batch)",
    "series": "use a smaller run.chunk_steps (rows kept on the device per launch)",
    "member": "lower voronoi.max_overlap or use fewer sensors",
    "cell_members": "lower voronoi.max_overlap or use fewer sensors",
    "poly": "lower voronoi.max_neighbours or use fewer robots",
}


def estimate(scenarios: Scenario | list[Scenario], precision: str = "f64", render: bool | None = None,
             engine: str | None = None, chunk_steps: int | None = None, checkpoint: bool = False) -> Budget:
    """The budget of one batch (B = len(scenarios)); render: whether the
    animation is written (None: render.enabled); checkpoint: whether the run
    saves checkpoints (`taichi-mas run --out`: taichi_mas/checkpoint.py)."""
    scs = [scenarios] if isinstance(scenarios, Scenario) else list(scenarios)
    sc = scs[0]
    B = len(scs)
    nx, ny = sc.grid.nx, sc.grid.ny
    nodes = nx * ny
    S, R = sensor_count(sc), sc.n_robots
    with naming_overrides(sc):
        name = drivers.choose(sc, engine)
    chunk = max(1, chunk_steps or drivers.default_chunk_steps(sc, B, name))
    rb = REAL_BYTES[precision]
    sh = sized_shape(scs, chunk, precision)
    driver = drivers.DRIVERS[name]
    specs = {**State.specs(sh), **driver.scratch_specs(sh)}  # what State.get allocates for this driver
    for name_, sp in specs.items():
        if math.prod(sp.shape) > MAX_INDEX:
            raise BudgetError(f"{sc.source_file or sc.name}: the field {name_} would hold {math.prod(sp.shape):,} "
                              f"elements {sp.shape}, more than the {MAX_INDEX:,} that Taichi's 32-bit indices reach; "
                              f"{FIXES_32.get(name_, FIXES_32['rho'])}")
    parts = {"fields": spec_bytes(specs, precision)}
    parts["process"] = driver.process_bytes
    driver_parts = driver.budget_parts(sc, sh)
    parts.update(driver_parts)
    n_cols = eng.n_columns(R)
    # every row is kept on the host (sim.rows), and member 0's are joined once more for its files
    parts["rows kept"] = (B + 1) * (sc.n_steps + 1) * n_cols * 8
    n_snap = len({round(t / sc.time.dt) for t in (*sc.render.snapshots, 0.0) if t <= sc.time.T}) \
        if sc.render.snapshots else 0
    parts["snapshots"] = n_snap * (nodes * rb + S * 12 + R * 7 * 8)
    render = sc.render.enabled if render is None else render
    if render:
        rd = sc.render
        n_frames = sc.n_steps // rd.stride + 2
        nvx, nvy = view_size(nx, ny, rd.max_view)
        # kept views, encoded frames, the renderer's fields, RENDER_PROCESS_BYTES
        parts["animation"] = (min(BUFFER_BYTES, n_frames * nvx * nvy * 4) + n_frames * rd.width * rd.height
                              + rd.width * rd.height * 40 + nvx * nvy * 32 + RENDER_PROCESS_BYTES)
    if checkpoint and sc.run.checkpoint_every > 0:  # with 0 only a signal saves, and may not fit
        # a save holds a copy of every field it reads and the pickled bytes of
        # them at once, and pickling grows its buffer as it goes (measured:
        # a peak of 2.5x the fields), besides the rows so far (copied, pickled)
        state = spec_bytes(saved_specs(specs), precision) + sum(driver_parts[k] for k in driver.checkpoint_parts
                                                                if k in driver_parts)
        parts["checkpoint save"] = 3 * state + 2 * (sc.n_steps + 1) * n_cols * 8
    setup = S * 120  # positions, the bilinear stencil and their temporaries
    if sc.initial.type == "file":
        setup += nodes * 16  # the file's array and its f64 copy
    parts["set-up"] = setup
    steps, subs = sc.n_steps, sc.substeps
    rate, rate_what = measured_rate(precision, nodes, subs)
    available, what = available_memory()
    return Budget(where=sc.source_file or sc.name, parts=parts, available=available, available_what=what,
                  node_updates=float(B) * nodes * steps * subs, steps=steps, substeps=subs, nodes=nodes,
                  members=B, precision=precision, shape=sh, engine=name, rate=rate, rate_what=rate_what)


def available_memory() -> tuple[int | None, str]:
    """Bytes this process may still allocate: the machine's available memory,
    or the cgroup's limit less its use where that is smaller."""
    best, what = None, "this machine"
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    best = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    for limit_file, use_file in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                                 ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                                  "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            limit = Path(limit_file).read_text().strip()
            use = int(Path(use_file).read_text().strip())
        except (OSError, ValueError):
            continue
        use -= _reclaimable(Path(limit_file).parent)  # page cache the kernel drops before it refuses
        if limit.isdigit() and int(limit) < 2 ** 60:
            left = int(limit) - use
            if best is None or left < best:
                best, what = max(left, 0), "this process's memory limit (cgroup)"
        break
    if best is not None and what == "this machine":
        what = "this machine (available memory)"
    return best, what


def _reclaimable(cgroup: Path) -> int:
    """Bytes of the cgroup's use that are inactive page cache (memory.stat)."""
    try:
        for line in (cgroup / "memory.stat").read_text().splitlines():
            key, _, val = line.partition(" ")
            if key in ("inactive_file", "total_inactive_file"):
                return int(val)
    except (OSError, ValueError):
        pass
    return 0


def measured_rate(precision: str, nodes: int, substeps: int) -> tuple[float, str]:
    """Node-updates/s: the stencil rate `taichi-mas bench` measured on this CPU
    (benchmarks/results.json, the grid size nearest this one), else a stated default."""
    try:
        rows = json.loads(RESULTS.read_text())
    except (OSError, ValueError):
        rows = []
    env = next((r for r in rows if r.get("row") == "environment"), {})
    here = _device_name("x64")
    if env.get("device") == here:
        cand = [r for r in rows if r.get("row") == "stencil" and r.get("precision") == precision
                and r.get("n_sub") == 1 and r.get("fast_nodes_per_s")]
        if cand:
            best = min(cand, key=lambda r: abs(math.log(r["n"] ** 2 / max(nodes, 1))))
            return best["fast_nodes_per_s"], f"measured by taichi-mas bench on this CPU at {best['n']}^2"
    return DEFAULT_RATE[precision], "a default; `taichi-mas bench` measures this machine's rate"


def size_text(n: float) -> str:
    """Bytes in binary units, 3 digits."""
    for unit, k in (("TiB", 2 ** 40), ("GiB", 2 ** 30), ("MiB", 2 ** 20), ("KiB", 2 ** 10)):
        if n >= k:
            return f"{n / k:.3g} {unit}"
    return f"{int(n)} B"


def _duration(s: float) -> str:
    if s < 120:
        return f"{s:.3g} s"
    if s < 7200:
        return f"{s / 60:.3g} min"
    if s < 2 * 86400:
        return f"{s / 3600:.3g} h"
    return f"{s / 86400:.3g} days"


__all__ = ["Budget", "BudgetError", "estimate", "combine", "available_memory", "measured_rate", "size_text"]
