"""The one place that starts Taichi (STYLE.md rule 1)."""

from __future__ import annotations

import contextlib
import ctypes.util
import io
import logging
import os
import platform
import subprocess
import sys
import warnings
from dataclasses import dataclass

import numpy as np

from . import __version__, vulkan


log = logging.getLogger("taichi_mas")

ARCHES = ("cpu", "gpu", "cuda", "vulkan")
PRECISIONS = ("f32", "f64")
OFFLINE_CACHE_BYTES = 1 << 30  # see init


@dataclass(frozen=True)
class Runtime:
    """What :func:`init` chose; echoed into every summary.json."""

    arch: str  # the arch Taichi actually runs on
    requested_arch: str
    precision: str
    seed: int
    device: str
    fast_math: bool = False  # True only where asked for (the bench's fast-math row)


_current: Runtime | None = None
_CACHES: dict[str, object] = {}  # name -> a cache of objects holding Taichi fields (see cache)


def cache(name: str, factory=dict):
    """The cache `name` of objects that hold Taichi fields (States, binners,
    renderers), made by factory() on first use. Every re-initialisation of
    Taichi frees all fields, so init clears every cache: the one place that
    does, instead of each module watching the runtime."""
    c = _CACHES.get(name)
    if c is None:
        c = _CACHES[name] = factory()
    return c


def current() -> Runtime:
    if _current is None:
        raise RuntimeError("taichi_mas.runtime.init() has not been called")
    return _current


def ensure(precision: str, arch: str | None = None) -> Runtime:
    """The current runtime if it has this precision (and arch, when given);
    else a new one (which drops every field: the caches are cleared in init)."""
    rt = _current
    if rt is None or rt.precision != precision or (arch and arch != rt.requested_arch):
        rt = init(arch or (rt.requested_arch if rt else None), precision, rt.seed if rt else 0,
                  fast_math=rt.fast_math if rt else False)
    return rt


def on_gpu() -> bool:
    """Taichi runs on a GPU arch (CUDA, Vulkan); False before any init."""
    return _current is not None and _current.arch not in ("x64", "arm64")


def llvm_backend() -> bool:
    """The running arch compiles through LLVM (CPU, CUDA): f64 exp/log/trig
    and 64-bit atomics exist there, and not in Taichi's SPIR-V (Vulkan).
    Read when a kernel compiles (fmath, the renderer's depth buffer)."""
    return _arch_name(taichi_config().arch) in ("x64", "arm64", "cuda", "amdgpu")


def static_loop_cap() -> int:
    """The largest loop of compile-time size a kernel may have on the running
    arch: Vulkan's dispatch limit there (taichi_mas/vulkan.py), else 2^31 - 1."""
    if _current is not None and _current.arch == "vulkan":
        return vulkan.static_loop_cap(_current.device)
    return 2 ** 31 - 1


def real_dtype():
    import taichi as ti

    return ti.f64 if current().precision == "f64" else ti.f32


class ArchError(ValueError):
    """An arch this project does not know; the message names where it came from."""


def arch_choice(arch: str | None = None, pop: bool = False) -> str:
    """The arch asked for: the flag, else ``TI_ARCH`` (ours or Taichi's
    x64/arm64), else cpu. pop: take TI_ARCH out of the environment."""
    env = os.environ.get("TI_ARCH")
    if env:
        env = {"x64": "cpu", "arm64": "cpu"}.get(env, env)
    chosen = arch or env or "cpu"
    if chosen not in ARCHES:
        where = f"--arch {arch!r}" if arch else f"the environment variable TI_ARCH={env!r}"
        fix = "" if arch else "; unset TI_ARCH or set it to one of those (or to Taichi's x64 or arm64)"
        raise ArchError(f"{where} is not one of {', '.join(ARCHES)}{fix}")
    if pop:  # only once checked: a bad value must fail every init, not just the first
        os.environ.pop("TI_ARCH", None)
    return chosen


def init(arch: str | None = None, precision: str = "f64", seed: int = 0,
         offline_cache: bool = True, quiet: bool = True, fast_math: bool = False) -> Runtime:
    """Initialise Taichi once per process.

    arch: CLI flag, else ``TI_ARCH``, else ``cpu``. ``gpu`` falls back to the
    CPU with a warning where no GPU backend starts. Calling again with the same
    choice is a no-op; with another choice Taichi is reset.
    """
    global _current
    env = os.environ.get("TI_ARCH")
    where = f"--arch {arch}" if arch or not env else f"TI_ARCH={env}"  # what a message names
    arch = arch_choice(arch, pop=True)  # Taichi reads TI_ARCH too, and knows no "cpu" or "gpu"

    if arch == "vulkan" and not vulkan.devices():
        raise ArchError(f"{where}: no Vulkan device found; install a Vulkan driver (Mesa's CPU driver: "
                        "apt-get install mesa-vulkan-drivers libvulkan1), or use --arch cpu")
    if precision not in PRECISIONS:
        raise ValueError(f"--precision {precision!r} is not one of {', '.join(PRECISIONS)}")
    if _current and (_current.requested_arch, _current.precision, _current.seed, _current.fast_math) == \
            (arch, precision, seed, fast_math):
        return _current

    import taichi as ti

    if _current is not None:
        ti.reset()
        for c in _CACHES.values():
            c.clear()  # their fields died with the reset
    fp = ti.f64 if precision == "f64" else ti.f32
    # cfg_optimization: Taichi's own control-flow-graph passes (store forwarding,
    # dead stores) before LLVM's, which does the same again. Off, the fused
    # driver compiled in 1.9 s instead of 3.8 s and no row of `taichi-mas bench
    # --quick` ran slower (paper 9.36 vs 9.22 ms, stencil and Lloyd within noise)
    # fast_math=False: with Taichi's default (True) LLVM may contract a*b+c
    # into an FMA and reassociate sums, and does so differently per kernel and
    # per CPU; the serial (B = 1) and batched kernels then differed by 2e-16 on
    # an AVX-512 Xeon and not on an AMD EPYC. Strict IEEE order makes a batch
    # member equal its single run, and a run equal its rerun, on any x86-64
    kw = dict(default_fp=fp, default_ip=ti.i32, random_seed=seed, cfg_optimization=False,
              fast_math=fast_math, offline_cache=offline_cache, log_level=ti.WARN if quiet else ti.INFO)
    # offline cache: Taichi's default cap, 100 MB with LRU cleaning, holds
    # about what one test run compiles (26 MB) plus a few large scenarios; past
    # it, kernels met a moment ago recompiled (a 9 s first run of a cached
    # shape). 1 GiB keeps the bench, the tests and the configs warm together
    if "TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES" not in os.environ:  # the user's own cap wins
        kw["offline_cache_max_size_of_files"] = OFFLINE_CACHE_BYTES
    fallback_why = ""
    if arch == "cuda" and not _has_library("cuda"):
        # without it Taichi prints two warnings of its own before falling back
        arch_t, fallback_why = "cpu", "no CUDA driver (libcuda) found"
    elif arch == "gpu":
        # CUDA where its driver library is there (Taichi 1.7's own ti.gpu
        # probe segfaults where libcuda is missing), else a Vulkan GPU, else
        # the CPU: Mesa's CPU Vulkan driver is slower than the CPU backend
        # and is only used when asked for by name (--arch vulkan)
        pick = vulkan.chosen()  # the device Taichi's Vulkan backend would use
        arch_t = "cuda" if _has_library("cuda") else ("vulkan" if pick and pick[1] != "CPU" else "cpu")
        if arch_t == "cpu":
            cpu_vk = [d[0] for d in vulkan.devices() if d[1] == "CPU"]
            fallback_why = "no CUDA driver (libcuda) and no Vulkan GPU found" + (
                f" (the Vulkan device here, {cpu_vk[0]}, is a CPU driver: --arch vulkan runs on it)"
                if cpu_vk else "")
    else:
        arch_t = arch
    if arch_t == "vulkan":
        kw.update(vulkan.init_options())
    target = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan}[arch_t]
    _plain_source_positions(ti)
    with contextlib.redirect_stdout(io.StringIO()):  # Taichi prints "[Taichi] Starting on arch=..." each time
        ti.init(arch=target, **kw)
    actual = _arch_name(taichi_config().arch)
    if arch != "cpu" and actual in ("x64", "arm64"):
        why = fallback_why or f"the {arch_t} backend could not start"
        warnings.warn(f"{where}: {why}; running on the CPU ({actual})", RuntimeWarning, stacklevel=2)
    _current = Runtime(arch=actual, requested_arch=arch, precision=precision, seed=seed,
                       device=_device_name(actual), fast_math=fast_math)
    log.info("taichi initialised: %s", _current)
    return _current


def cpu_threads() -> int:
    """Taichi's CPU threads where it runs; before init, this machine's cores
    (what Taichi takes by default)."""
    return taichi_config().cpu_max_num_threads if _current is not None else (os.cpu_count() or 1)


def taichi_config():
    """Taichi's running configuration (arch, threads, bounds checks): read
    through this one function, because Taichi 1.7 offers it only as a private
    API (ti.lang.impl.current_cfg)."""
    import taichi as ti

    return ti.lang.impl.current_cfg()


def _plain_source_positions(ti) -> None:
    """Taichi 1.7 formats, for every AST node of every kernel it builds, a
    source line with a caret hint wrapped by textwrap, even when the kernel
    then comes from the offline cache. That formatting was half of a warm
    first Lloyd step (2.15 s -> 1.13 s at 512^2, `python
    benchmarks/lloyd_bench.py`-style warm-up). Nodes get the file, line,
    function and source line instead; compile errors still name all four.
    Other Taichi versions are left alone (the hook is private)."""
    if tuple(ti.__version__[:2]) != (1, 7):
        return
    from taichi.lang.ast import ast_transformer_utils as atu

    ctx = getattr(atu, "ASTTransformerContext", None)
    if ctx is None or not hasattr(ctx, "get_pos_info") or getattr(ctx.get_pos_info, "_taichi_mas", False):
        return

    def get_pos_info(self, node):
        line = node.lineno + self.lineno_offset
        return f'File "{self.file}", line {line}, in {self.func.func.__name__}:\n{self.src[node.lineno - 1]}\n'

    get_pos_info._taichi_mas = True
    ctx.get_pos_info = get_pos_info


def _has_library(name: str) -> bool:
    return ctypes.util.find_library(name) is not None


def _arch_name(a) -> str:
    return str(a).split(".")[-1]


def _device_name(arch: str) -> str:
    if arch in ("x64", "arm64"):
        cpu = platform.processor() or platform.machine()
        try:
            with open("/proc/cpuinfo") as f:
                for line in f:
                    if line.startswith("model name"):
                        cpu = line.split(":", 1)[1].strip()
                        break
        except OSError:
            pass
        return f"{cpu} ({os.cpu_count()} threads)"
    if arch == "vulkan":
        return vulkan.device_name() or "vulkan device"
    if arch == "cuda":
        try:
            out = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                                 capture_output=True, text=True, timeout=10)
            return out.stdout.strip().splitlines()[0]
        except Exception:  # nvidia-smi absent: the arch name still says enough
            return "cuda device"
    return arch


def versions() -> dict:
    import taichi as ti

    return {"taichi_mas": __version__, "taichi": ".".join(map(str, ti.__version__)),
            "numpy": np.__version__, "python": sys.version.split()[0],
            "platform": platform.platform()}
