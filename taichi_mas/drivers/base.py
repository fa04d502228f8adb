"""The driver contract: what every driver declares and does.

A driver decides how the phases of a step (:mod:`taichi_mas.step`) are
launched, never what they are or their order. Besides its three calls it
declares, for the rest of the package to ask (config checks, the memory
budget, checkpoints, the Simulation), through :mod:`taichi_mas.drivers`:

- ``refusal(sc)``: why it cannot run a scenario, as a ConfigError naming
  the key, or None;
- ``runs_on_gpu``: whether it may run on a GPU arch ("auto" picks the GPU driver there);
- ``default_chunk_steps``: rows kept on the device between copies to NumPy;
- ``scratch_specs(shape)``: the fields of its own that the State allocates
  beside the model's (state.Spec, kind SCRATCH: written and read within a step);
- ``budget_parts(sc, shape)``: bytes it holds beyond the State's fields,
  by what holds them (the budget's parts);
- ``hook``: the control.controller hook where it runs one, else None;
- ``process_bytes``: what a process running it holds besides the fields (the budget's "process");
- ``checkpoint_fields()``: every field of its own that a later step reads
  (``checkpoint_parts`` names the budget parts that hold them).
"""

from __future__ import annotations

from ..errors import ConfigError


class Driver:
    name = ""
    runs_on_gpu = False
    default_chunk_steps = 100
    checkpoint_parts: tuple[str, ...] = ()
    # resident besides the fields: Python, NumPy, Taichi with LLVM and the compiled
    # kernels, an allowance by driver. Peak RSS less the fields measured 2026-12-15
    # from 118 to 231 MiB by how the process starts (`python -c` or the console
    # script) and the kernel cache: the paper config (fused) 148 MiB under
    # `/usr/bin/time -v taichi-mas run ... --no-render`; field-only f32 runs
    # (parallel) 122-231 MiB (benchmarks/memory_bench.py, /usr/bin/time)
    process_bytes = 240 * 2 ** 20
    hook = None  # the controllers.Hook that runs control.controller, in drivers that stop mid-step for it

    def __init__(self, sim):
        self.sim = sim

    @classmethod
    def refusal(cls, sc) -> ConfigError | None:
        return None

    @classmethod
    def scratch_specs(cls, sh) -> dict:
        return {}

    @classmethod
    def budget_parts(cls, sc, shape) -> dict[str, int]:
        return {}

    def checkpoint_fields(self) -> dict:
        return {}

    def before_restore(self, arrays: dict) -> None:
        """Fit the driver's own fields to a checkpoint's arrays before they are written back."""

    # the three calls, each working on sim.st
    def warm_up(self, parity: int) -> None:
        """Compile every kernel that advance launches (the Simulation sets its
        state up again afterwards, so a warm-up may run a step that changes it)."""
        raise NotImplementedError

    def advance(self, n0: int, n_steps: int, parity: int, observe_last: bool) -> None:
        raise NotImplementedError

    def observe(self, n: int, parity: int) -> None:
        raise NotImplementedError
