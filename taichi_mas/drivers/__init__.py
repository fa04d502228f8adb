"""Drivers: how the phases of one control step (:mod:`taichi_mas.step`) are
launched, one module each; the contract they share is :mod:`.base`.

A driver advances the batch of a :class:`~taichi_mas.simulation.Simulation`
through its Taichi kernels; the Simulation keeps only the chunking between
tracker stops, the rows and the views. Every driver has the same three calls,
each working on ``sim.st`` (which refuses once another Simulation took the
fields over):

    warm_up(parity)                       compile what advance runs (the Simulation sets up again after it)
    advance(n0, n_steps, parity, last)    steps n0 .. n0+n_steps-1 into st.series rows 0..;
                                          last: also the observation at step n0+n_steps (the final row)
    observe(n, parity)                    the observation at step n into row 0, without advancing

This module is the one registry that names the concrete drivers: the rest
of the package asks it (:func:`choose`, :data:`DRIVERS`) and the contract.
Adding a driver is one new module here with a :class:`.base.Driver`
subclass, named in :data:`DRIVERS` (and in config's ``run.engine`` choices).
"""

from __future__ import annotations

from ..engine import n_columns
from ..errors import ConfigError
from ..runtime import current, on_gpu
from .base import Driver
from .fused import FusedDriver
from .gpu import GPUDriver
from .parallel import ParallelDriver


DRIVERS: dict[str, type[Driver]] = {"fused": FusedDriver, "parallel": ParallelDriver, "gpu": GPUDriver}


def make(name: str, sim) -> Driver:
    return DRIVERS[name](sim)


def choose(sc, name: str | None = None) -> str:
    """The driver of a run: run.engine (or name), refused in one line where
    that driver cannot run sc. "auto" picks, on a GPU arch, the GPU driver;
    on the CPU, the fused driver for small grids (which are launch-bound),
    else the parallel one; a controller or moving sensors need a driver
    that stops mid-step and moves a batch's sensors."""
    name = name or sc.run.engine
    gpu_arch = on_gpu()
    if name == "auto":
        if gpu_arch:
            name = "gpu"
        elif FusedDriver.refusal(sc) is None and sc.grid.nx * sc.grid.ny <= 128 * 128:
            name = "fused"
        else:
            name = "parallel"
    elif gpu_arch and not DRIVERS[name].runs_on_gpu:
        raise ConfigError(f"{sc.source_file or sc.name}: run.engine = {name!r} is a CPU driver and does not run on "
                          f"{current().arch}; use run.engine = \"gpu\" or \"auto\" (--set run.engine=auto)",
                          key="run.engine")
    if (refusal := DRIVERS[name].refusal(sc)) is not None:
        raise refusal
    return name


def default_chunk_steps(sc, B: int, name: str) -> int:
    """Rows kept on the device between two copies to NumPy (run.chunk_steps,
    else the driver's default), within ~32 MB of rows; independent of T so
    that runs of any length share compiled kernels."""
    budget = max(1, 4_000_000 // (B * n_columns(sc.n_robots)))
    return sc.run.chunk_steps or min(DRIVERS[name].default_chunk_steps, budget)


__all__ = ["DRIVERS", "Driver", "make", "choose", "default_chunk_steps"]
