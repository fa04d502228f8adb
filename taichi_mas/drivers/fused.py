"""The fused driver: one kernel launch runs many control steps of every member.

Small grids are launch-bound (a parallel loop over a 31 x 31 grid costs about
150 us to wake the thread pool), so :func:`advance_fused` runs each member's
steps serially inside one launch, members in parallel; a step is
:func:`advance_member`, which runs the phases of :data:`taichi_mas.step.PHASES`
in their order (one function each below, built from the per-item functions
of :mod:`taichi_mas.engine`, :mod:`taichi_mas.cells` and :mod:`taichi_mas.diffusion`).
"""

import taichi as ti

from .. import cells, diffusion
from ..engine import (C_MASS, C_UNAVOIDABLE, SPREAD, add_sources, close_robot, close_step, control_due, field_mass,
                      ledger_step, releasing, robot_step, write_row)
from ..errors import ConfigError
from ..layouts import sensors_move
from ..fields import SCRATCH, Spec
from ..step import PHASES
from .base import Driver


# --- the phases of taichi_mas.step, for one member, serially -----------------------------
# Each is (st, b, n, p, row, last): member b at step n, the field at parity p,
# the row of st.series it writes, and whether this is the final observation.
# What one phase hands the next within a step (the sums of the readings, the
# boundary inflow) goes through this driver's scratch fields (scratch_specs).

@ti.func
def _read_everywhere(st: ti.template(), b, n):
    """Whether phase read reads every sensor in sensor order: where a cell
    update is due, with Gabriel cells, or without robots. Else the exact
    cells read their sensors in update_cells' pass, in cell order."""
    due = control_due(st, b, n)
    if ti.static(st.n_robots == 0 or st.gabriel):
        due = True
    return due


@ti.func
def read(st: ti.template(), b, n, p, row, last):
    s_sum = ti.f64(0.0)
    n_safe = 0
    n_below = 0
    if _read_everywhere(st, b, n):
        s_sum, n_safe, n_below = cells.read_sensors(st, b, 0, st.n_sensors, n, p)
    st.obs_sum[b] = s_sum
    st.obs_safe[b] = n_safe
    st.obs_below[b] = n_below


@ti.func
def update_cells(st: ti.template(), b, n, p, row, last):
    if ti.static(st.n_robots > 0):
        lo = st.par[b].safe_min
        sd = st.par[b].noise_std
        everywhere = _read_everywhere(st, b, n)
        if control_due(st, b, n):
            for r in range(st.n_robots):
                cells.clear_cells(st, b, r)
            n_over = 0
            if ti.static(st.gabriel):
                for r in range(st.n_robots):
                    cells.gabriel_robot(st, b, r)
                for s in range(st.n_sensors):
                    n_over += cells.assign_gabriel(st, b, s)
            else:
                for s in range(st.n_sensors):
                    cells.assign_exact(st, b, s)
            for r in range(st.n_robots):
                cells.finish_centroid(st, b, r)
            cells.build_cell_lists(st, b)
            st.overlap[b] = n_over / ti.max(st.n_sensors, 1)
        # each cell's readings summed in cell order; when no cell update was
        # due this step, the exact cells read their sensors in the same pass
        hi = st.par[b].safe_max
        s_sum = st.obs_sum[b]  # phase read's: 0 where it read nothing
        n_safe = st.obs_safe[b]
        n_below = st.obs_below[b]
        for r in range(st.n_robots):
            acc = ti.f64(0.0)
            for e in range(st.cell_start[b, r], st.cell_start[b, r + 1]):
                s = st.cell_members[b, e]
                val = ti.f64(0.0)
                if everywhere:
                    val = ti.cast(st.reading[b, s], ti.f64)
                else:
                    val = cells.read_sensor(st, b, s, n, p, sd)
                    s_sum += val
                    n_safe += cells.is_safe(val, lo, hi)
                    n_below += cells.is_below(val, lo)
                acc += val
            st.cell_sum[b, r] = acc
        st.obs_sum[b] = s_sum
        st.obs_safe[b] = n_safe
        st.obs_below[b] = n_below


@ti.func
def control(st: ti.template(), b, n, p, row, last):
    pass  # control.controller needs a driver that stops mid-step: this one refuses it (FusedDriver.refusal)


@ti.func
def record(st: ti.template(), b, n, p, row, last):
    """The release rates and the row; the mass column of a step that goes on
    is left to its first substep, which sums it on the way."""
    release_on = releasing(st, b, n)
    for r in range(st.n_robots):
        cells.release_rate(st, b, r, release_on)
    mass = ti.f64(0.0)
    if last:
        mass = field_mass(st, b, p)
    write_row(st, b, row, n, mass, st.obs_sum[b], st.obs_safe[b], st.obs_below[b])
    ledger_step(st, b, n)


@ti.func
def advance_field(st: ti.template(), b, n, p, row, last):
    t = n * st.par[b].dt
    dt_s = st.par[b].dt_s
    inflow = ti.f64(0.0)
    q = p
    for sub in range(st.substeps):
        mass = ti.f64(0.0)
        for i in range(st.nx):
            if sub == 0:  # the mass of rho(t_n), summed while the row is in cache
                mass += diffusion.row_mass(st.rho, b, q, i, i == 0 or i == st.nx - 1)
            diffusion.diffuse_row(st.rho, st.par, st.bc, b, q, i)
            inflow += diffusion.row_inflow(st.rho, False, b, q, 0, st.par, st.bc, i, st.nx)
        if sub == 0:
            st.series[b, row, C_MASS] = mass * st.par[b].hx * st.par[b].hy
        add_sources(st, b, 1 - q, t + sub * dt_s)
        q = 1 - q
    st.step_inflow[b] = inflow


@ti.func
def close(st: ti.template(), b, n, p, row, last):
    close_step(st, b, st.step_inflow[b])
    for r in range(st.n_robots):
        close_robot(st, b, r)


@ti.func
def move(st: ti.template(), b, n, p, row, last):
    un = 0
    for r in range(st.n_robots):
        un += robot_step(st, b, r, n)
    st.series[b, row, C_UNAVOIDABLE] = un


MEMBER_PHASES = {"read": read, "update_cells": update_cells, "control": control, "record": record,
                 "advance_field": advance_field, "close_step": close, "move": move}


@ti.func
def advance_member(st: ti.template(), b, n0, n_steps, p0, observe_last):
    """Steps n0 .. n0+n_steps-1 of member b, serially: the phases of
    taichi_mas.step.PHASES in their order, unrolled at compile time; after
    the last step the observation once more where observe_last."""
    for m in range(n_steps + observe_last):
        n = n0 + m
        p = (p0 + m * st.substeps) % 2
        last = m == n_steps
        for phase in ti.static(PHASES):
            if ti.static(phase.observes):
                ti.static(MEMBER_PHASES[phase.name])(st, b, n, p, m, last)
            elif not last:
                ti.static(MEMBER_PHASES[phase.name])(st, b, n, p, m, last)


@ti.kernel
def advance_fused(st: ti.template(), n0: ti.i32, n_steps: ti.i32, p0: ti.i32, observe_last: ti.i32,
                  serial: ti.template()):
    """Steps n0 .. n0+n_steps-1 of every member; rows 0.. of st.series.

    With observe_last, also items 1-4 at step n0+n_steps (the final row).
    """
    if ti.static(serial):
        ti.loop_config(serialize=True)
        for b in range(st.B):
            advance_member(st, b, n0, n_steps, p0, observe_last)
    else:
        # Taichi's CPU backend runs a range-for of up to a few hundred
        # iterations on one thread (measured: 256 heavy iterations used one
        # core, 1,024 both) whatever loop_config(block_dim) says; so every
        # member owns SPREAD iterations, of which only the first works.
        for tb in range(st.B * SPREAD):
            if tb % SPREAD == 0:
                advance_member(st, tb // SPREAD, n0, n_steps, p0, observe_last)


class FusedDriver(Driver):
    name = "fused"
    runs_on_gpu = False  # one thread per member runs whole steps: a GPU would idle, lavapipe cuts it short
    default_chunk_steps = 2500  # a whole paper run per launch
    process_bytes = 160 * 2 ** 20  # the paper config measured 148 MiB (Driver.process_bytes)

    @classmethod
    def scratch_specs(cls, sh) -> dict[str, Spec]:
        """What one phase hands the next within a member's step: the sums of
        its readings (read, update_cells -> record) and its boundary inflow
        (advance_field -> close_step)."""
        return {"obs_sum": Spec("f64", (sh.B,), SCRATCH), "obs_safe": Spec("i32", (sh.B,), SCRATCH),
                "obs_below": Spec("i32", (sh.B,), SCRATCH), "step_inflow": Spec("f64", (sh.B,), SCRATCH)}

    @classmethod
    def refusal(cls, sc) -> ConfigError | None:
        """Why this driver cannot run sc, or None: its one kernel runs whole
        steps, each member's apart (docs/model.md §5.1, §14)."""
        s = sc.source_file or sc.name
        fix = "use run.engine = 'auto' (the parallel driver on a CPU, the GPU driver on a GPU)"
        if sc.control.controller:
            return ConfigError(f"{s}: run.engine = 'fused' runs whole steps in one kernel and cannot stop mid-step "
                               f"for control.controller; {fix}", key=("run.engine", "control.controller"))
        if sensors_move(sc):
            return ConfigError(f"{s}: run.engine = 'fused' runs each member's steps apart, and moving sensors "
                               f"(sensors.groups) are shared by the batch and move once a step for all of it; {fix}",
                               key=("run.engine", "sensors.groups"))
        return None

    def warm_up(self, parity: int) -> None:
        """Compile the one kernel that advance and observe launch."""
        st = self.sim.st
        advance_fused(st, 0, 0, parity, 0, st.B == 1)  # no step: compiles, runs nothing

    def advance(self, n0: int, n_steps: int, parity: int, observe_last: bool) -> None:
        st = self.sim.st
        advance_fused(st, n0, n_steps, parity, int(observe_last), st.B == 1)

    def observe(self, n: int, parity: int) -> None:
        st = self.sim.st
        advance_fused(st, n, 0, parity, 1, st.B == 1)
