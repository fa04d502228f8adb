"""One control step: its phases, in order (docs/model.md §11).

This is the one description of a step. A driver (taichi_mas/drivers/)
decides how each phase is launched: a few parallel launches (parallel,
GPU), or all of them inside one kernel per member (fused, whose kernel
walks :data:`PHASES` at compile time). It never decides what the phases
are or in which order they run.

Each phase names the driver method that launches it. The observation of a
step (items 1-4) is the phases with ``observes``: after the last step it
is done once more, for the final row. The warm-up of the parallel and GPU
drivers is the same list run at :data:`WARM_STEP`, before any member's
reaction step (no cell update is due, no robot moves or releases); a phase
that has work only where a member is due (the cell update, the controller)
compiles that work there. The fused driver's one kernel holds the whole
list, and its warm-up compiles that kernel. The Simulation then sets its
state up again, so a warm-up compiles exactly what a step launches and
leaves nothing behind.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Phase:
    name: str  # the driver's method: name(st, at)
    items: str  # docs/model.md §11
    what: str
    observes: bool  # part of a step's observation (done once more after the last step)


PHASES = (
    Phase("read", "1", "read every sensor; sum the readings, count the safe and overdosed ones", True),
    Phase("update_cells", "2-3", "where due, the cells, centroids and overlap; every step each cell's reading sum",
          True),
    Phase("control", "2-3", "control.controller's targets and release rates (Python, once for the batch)",
          True),
    Phase("record", "3-4", "the release rates, the row of t_n, the ledger's terms of step n", True),
    Phase("advance_field", "5", "the field's substeps with the disturbances and the actuators", False),
    Phase("close_step", "5", "the step's terms into the ledger's books (the parallel driver: and the row's mass, "
          "which its first pass summed)", False),
    Phase("move", "6", "the robots, against the obstacles; moving sensors", False),
)
OBSERVATION = tuple(p for p in PHASES if p.observes)
WARM_STEP = -1  # the step the warm-up runs: before every member's reaction step


@dataclass(frozen=True)
class At:
    """Where in the run a phase works: step n, the field's parity p at t_n,
    the row of st.series it writes, and the step's time and substeps; last,
    the observation after the last step (no field pass follows it, so its
    record sums the field's mass itself)."""

    n: int
    p: int
    row: int
    t: float
    substeps: int
    dt_s: float
    last: bool = False


def run_step(driver, st, at: At) -> None:
    """The phases of step at.n in order (only the observation where at.last)."""
    for phase in OBSERVATION if at.last else PHASES:
        getattr(driver, phase.name)(st, at)
