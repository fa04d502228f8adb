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

import taichi as ti

from .params import struct_type
from .runtime import llvm_backend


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


# --- whole-field transfers for large 2D fields ---------------------------------------
# Taichi's own fill / to_numpy / from_numpy launch one thread per element, in
# a dispatch sized at compile time; Vulkan caps a dispatch at 65,535
# workgroups, which with lavapipe's workgroups of 8 (taichi_mas/vulkan.py)
# is 524,280 elements: a 1024 x 512 frame buffer is over it. These loop over
# rows, one thread each, so a 16384 x 16384 image still fits.

@ti.kernel
def fill_rows(f: ti.template(), value: ti.i64):
    for i in range(f.shape[0]):
        for j in range(f.shape[1]):
            f[i, j] = ti.cast(value, f.dtype)


@ti.kernel
def rows_to_numpy(f: ti.template(), out: ti.types.ndarray()):
    for i in range(f.shape[0]):
        for j in range(f.shape[1]):
            out[i, j] = f[i, j]


@ti.kernel
def rows_from_numpy(f: ti.template(), a: ti.types.ndarray()):
    for i in range(f.shape[0]):
        for j in range(f.shape[1]):
            f[i, j] = a[i, j]


def plain_fields(obj, prefix: str) -> dict:
    """name -> Taichi field, for the plain (non-struct) fields among obj's attributes."""
    out = {}
    for k, v in sorted(vars(obj).items()):
        if isinstance(v, ti.Field) and not isinstance(v, ti.StructField):
            out[f"{prefix}{k}"] = v
    return out
