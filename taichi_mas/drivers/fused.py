"""The fused driver: one kernel launch runs many control steps of every member.

Small grids are launch-bound (a parallel loop over a 31 x 31 grid costs about
150 us to wake the thread pool), so :func:`advance_fused` runs each member's
steps serially inside one launch, members in parallel; the order of a step
is :func:`advance_member` (docs/model.md §11, items 1-6), built from the
per-item functions of :mod:`taichi_mas.engine`, :mod:`taichi_mas.cells` and
:mod:`taichi_mas.diffusion`.
"""

import taichi as ti

from .. import cells, diffusion, params as I
from ..engine import (C_MASS, C_UNAVOIDABLE, SPREAD, add_sources, close_robot, close_step, control_due, field_mass,
                      is_active, ledger_step, robot_step, write_row)
from ..errors import ConfigError
from ..layouts import sensors_move
from .base import Driver


@ti.func
def observe_member(st: ti.template(), b, n, p, row, with_mass):
    """docs/model.md §11 items 1-4 for member b at step n (serial). Without with_mass
    the mass column is left to the first substep, which sums it on the way."""
    s_sum = ti.f64(0.0)
    n_safe = 0
    n_below = 0
    lo = st.par[b].safe_min
    hi = st.par[b].safe_max
    sd = st.par[b].noise_std
    due = control_due(st, b, n)
    if ti.static(st.n_robots == 0 or st.gabriel):
        due = True  # read in sensor order below
    if due:
        s_sum, n_safe, n_below = cells.read_sensors(st, b, 0, st.n_sensors, n, p)
    if ti.static(st.n_robots > 0):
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
        for r in range(st.n_robots):
            acc = ti.f64(0.0)
            for e in range(st.cell_start[b, r], st.cell_start[b, r + 1]):
                s = st.cell_members[b, e]
                val = ti.f64(0.0)
                if due:
                    val = ti.cast(st.reading[b, s], ti.f64)
                else:
                    val = cells.read_sensor(st, b, s, n, p, sd)
                    s_sum += val
                    n_safe += cells.is_safe(val, lo, hi)
                    n_below += cells.is_below(val, lo)
                acc += val
            st.cell_sum[b, r] = acc
        release_on = is_active(st, b, n) and st.ipar[b].mode != I.Mode.UNCONTROLLED
        for r in range(st.n_robots):
            cells.release_rate(st, b, r, release_on)
    mass = ti.f64(0.0)
    if with_mass:
        mass = field_mass(st, b, p)
    write_row(st, b, row, n, mass, s_sum, n_safe, n_below)
    ledger_step(st, b, n)


@ti.func
def advance_member(st: ti.template(), b, n0, n_steps, p0, observe_last):
    """Steps n0 .. n0+n_steps-1 of member b, serially (docs/model.md §11, items 1-6)."""
    p = p0
    for m in range(n_steps + observe_last):
        n = n0 + m
        observe_member(st, b, n, p, m, m == n_steps)
        if m < n_steps:
            t = n * st.par[b].dt
            dt_s = st.par[b].dt_s
            inflow = ti.f64(0.0)
            for sub in range(st.substeps):
                mass = ti.f64(0.0)
                for i in range(st.nx):
                    mass += diffusion.diffuse_row(st.rho, st.par, st.bc, b, p, i)
                    inflow += diffusion.row_inflow(st.rho, False, b, p, 0, st.par, st.bc, i, st.nx)
                if sub == 0:  # the mass of rho(t_n), read by this pass anyway
                    st.series[b, m, C_MASS] = mass * st.par[b].hx * st.par[b].hy
                add_sources(st, b, 1 - p, t + sub * dt_s)
                p = 1 - p
            close_step(st, b, inflow)
            for r in range(st.n_robots):
                close_robot(st, b, r)
            un = 0
            for r in range(st.n_robots):
                un += robot_step(st, b, r, n)
            st.series[b, m, C_UNAVOIDABLE] = un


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
