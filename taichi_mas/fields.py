"""Fields allocated together, in one field tree per element size.

Taichi's SPIR-V backend (Vulkan) packs the fields of a tree one after the
other without aligning each to its element size: an f64 field that follows
an odd number of 4-byte elements starts at an offset of 4 mod 8, and its
reads and writes then overlap the field before it (measured on Taichi 1.7.4:
with ``--precision f32`` the last node of rho was overwritten; with Gabriel
cells the obstacle never moved; the same bug is taichi-dev/taichi#8803, open:
the element index of an access is its byte offset shifted right, which
truncates). On those backends a Group puts the fields of each element size
in a tree of their own, so no field shares a tree with one of another size.

    g = Group()
    a = g.field(ti.f64, (B, n))
    p = g.struct(params.REAL, ti.f64, (B,))
    g.place()          # before any kernel touches them
"""

import math
from dataclasses import dataclass

import numpy as np
import taichi as ti
from taichi.lang.util import to_numpy_type

from .params import struct_type
from .runtime import llvm_backend, static_loop_cap


INFO = "info"  # set up from the configs by Simulation.reset(); no step changes it
STATE = "state"  # what one step hands to the next: a checkpoint holds it
SCRATCH = "scratch"  # written and read within one step (or one chunk of rows)
BYTES = {"f64": 8, "i32": 4}


@dataclass(frozen=True)
class Spec:
    """One field: its element type ("real" is the run's precision), its shape
    and its kind (INFO, STATE or SCRATCH). Allocation (State), the memory
    budget and checkpoints all read these."""

    dtype: str
    shape: tuple[int, ...]
    kind: str

    def nbytes(self, precision: str) -> int:
        return (4 if self.dtype == "real" and precision == "f32" else BYTES.get(self.dtype, 8)) * math.prod(self.shape)


def spec_bytes(specs: dict[str, Spec], precision: str) -> int:
    return sum(s.nbytes(precision) for s in specs.values())


DTYPES = {"f64": ti.f64, "i32": ti.i32}


def _size(dtype) -> int:
    return {ti.f64: 8, ti.i64: 8, ti.u64: 8, ti.f32: 4, ti.i32: 4, ti.u32: 4}.get(dtype, 1)


class Group:
    def __init__(self):
        self._pending = []  # (element size, order, field or struct field, shape)
        self.trees = []

    def field(self, dtype, shape):
        f = ti.field(dtype)
        self._pending.append((_size(dtype), len(self._pending), f, tuple(shape)))
        return f

    def from_specs(self, specs: dict) -> dict:
        """name -> a field of each Spec (element types f64 and i32; "real" is the State's own)."""
        return {name: self.field(DTYPES[sp.dtype], sp.shape) for name, sp in specs.items()}

    def struct(self, decl, dtype, shape):
        """A struct field of one element type (params.struct_type), members side by side."""
        f = struct_type(decl, dtype).field()
        self._pending.append((_size(dtype), len(self._pending), f, tuple(shape)))
        return f

    def place(self):
        """Where the bug is (SPIR-V backends), one tree per element size:
        within a tree every offset is then a multiple of its elements' size,
        whatever order Taichi lays the fields out in (sorting them by size in
        one tree still overlapped an f64 field with an i32 one on Vulkan).
        Elsewhere Taichi's root tree in declaration order, as before: a tree of
        its own is compiled apart, which cost a CPU start-up 10 ms."""
        if llvm_backend():  # Taichi's root tree, as ti.field(shape=...) would: built with the first launch
            for _, _, f, shape in self._pending:
                members = list(f.field_dict.values()) if isinstance(f, ti.StructField) else [f]
                ti.root.dense(ti.axes(*range(len(shape))), shape).place(*members)
            self._pending = []
            return
        self.trees = []
        for size in sorted({e[0] for e in self._pending}, reverse=True):
            fb = ti.FieldsBuilder()
            for _, _, f, shape in (e for e in self._pending if e[0] == size):
                members = list(f.field_dict.values()) if isinstance(f, ti.StructField) else [f]
                fb.dense(ti.axes(*range(len(shape))), shape).place(*members)
            self.trees.append(fb.finalize())
        self._pending = []


# --- loops past Vulkan's dispatch limit ----------------------------------------------
# A loop whose size Taichi knows at compile time is dispatched as one thread
# per iteration, and Vulkan caps a dispatch at 65,535 workgroups
# (runtime.static_loop_cap: 8.4 M iterations at Taichi's workgroups of 128,
# 524,280 at lavapipe's of 8); past it the launch fails. Past the cap a
# loop here runs in chunks, each thread taking per_thread(n) iterations, all
# sizes still fixed at compile time; where the loop fits a chunk is one
# iteration (on the CPU always), so the loop is the plain one. (The GPU
# driver's hot loops take a bound known at launch instead, which Taichi runs
# on a fixed grid of threads that stride over the iterations: drivers/gpu.py.)

def fits(n: int) -> bool:
    """A loop of n iterations, its size fixed at compile time, dispatches on the running arch."""
    return n <= static_loop_cap()


def per_thread(n: int) -> int:
    """Iterations a thread takes so that a loop of n fits the dispatch limit:
    1 wherever it fits (always on the CPU). A kernel loops
    ``for c in range(ti.static(threads(n))):`` then ``lo, hi = chunk(c, n)``
    and ``for e in range(lo, hi):``, every size fixed at compile time."""
    k = 1
    while not fits(-(-n // k)):
        k *= 2
    return k


def threads(n: int) -> int:
    """Threads of a loop of n in chunks of per_thread(n)."""
    return -(-n // per_thread(n))


@ti.func
def chunk(c, n: ti.template()):
    """Iterations [lo, hi) of thread c of a loop of n in chunks of per_thread(n)."""
    k = ti.static(per_thread(n))
    return c * k, ti.min(c * k + k, n)


@ti.func
def element(f: ti.template(), e):
    """The index (a vector) of element e of f in row-major order."""
    idx = ti.Vector([0] * ti.static(len(f.shape)), dt=ti.i32)
    r = e
    for d in ti.static(range(len(f.shape) - 1, -1, -1)):
        idx[d] = r % ti.static(f.shape[d])
        r = r // ti.static(f.shape[d])
    return idx


# --- whole-field transfers at any size -------------------------------------------------
# Taichi's own fill / to_numpy / from_numpy launch one thread per element in
# a dispatch sized at compile time, so past the dispatch limit they fail like
# any loop (lavapipe: a 1024 x 512 frame buffer, 2 x 262,144 sensor
# coordinates). These run element by element in chunks of per_thread(n).

FILL, OUT, IN = 0, 1, 2  # what _each does at an element


@ti.func
def _at(f: ti.template(), a: ti.template(), op: ti.template(), value, idx):
    if ti.static(op == FILL):
        f[idx] = ti.cast(value, f.dtype)
    elif ti.static(op == OUT):
        a[idx] = f[idx]
    else:
        f[idx] = a[idx]


@ti.func
def _each(f: ti.template(), a: ti.template(), op: ti.template(), value):
    n = ti.static(math.prod(f.shape))
    k = ti.static(per_thread(n))
    if ti.static(k == 1):
        for idx in ti.grouped(f):
            _at(f, a, op, value, idx)
    else:
        for c in range(ti.static(threads(n))):
            lo, hi = chunk(c, n)
            for e in range(lo, hi):
                _at(f, a, op, value, element(f, e))


@ti.func
def load(f: ti.template(), a: ti.template()):
    """f = a (an array of f's shape), inside a kernel."""
    _each(f, a, IN, 0)


@ti.func
def set_all(f: ti.template(), value):
    """Every element of f = value, inside a kernel."""
    _each(f, f, FILL, value)


@ti.kernel
def fill(f: ti.template(), value: ti.i64):
    set_all(f, value)


@ti.kernel
def copy_out(f: ti.template(), out: ti.types.ndarray()):
    """out = f, out an array of f's shape and dtype."""
    _each(f, out, OUT, 0)


@ti.kernel
def copy_in(f: ti.template(), a: ti.types.ndarray()):
    load(f, a)


def to_numpy(f) -> np.ndarray:
    """A scalar field's values, at any size (Taichi's own where its dispatch fits)."""
    if fits(math.prod(f.shape)):
        return f.to_numpy()
    _scalar(f)
    out = np.empty(f.shape, dtype=to_numpy_type(f.dtype))
    copy_out(f, out)
    return out


def from_numpy(f, a: np.ndarray) -> None:
    """f = a, at any size; a must have f's shape (as Taichi's own requires)."""
    if fits(math.prod(f.shape)):
        f.from_numpy(a)
        return
    _scalar(f)
    if tuple(np.shape(a)) != tuple(f.shape):
        raise ValueError(f"from_numpy: an array of shape {np.shape(a)} for a field of shape {tuple(f.shape)}")
    copy_in(f, np.ascontiguousarray(a, dtype=to_numpy_type(f.dtype)))


def _scalar(f) -> None:
    if not isinstance(f, ti.ScalarField):
        raise TypeError(f"the chunked copies take scalar fields, not {type(f).__name__}")


def plain_fields(obj, prefix: str) -> dict:
    """name -> Taichi field, for the plain (non-struct) fields among obj's attributes."""
    out = {}
    for k, v in sorted(vars(obj).items()):
        if isinstance(v, ti.Field) and not isinstance(v, ti.StructField):
            out[f"{prefix}{k}"] = v
    return out
