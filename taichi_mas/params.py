"""Per-member parameters: what may differ between the members of a batch.

A batch of B scenarios shares shapes (grid, sensors, robot count, substeps:
simulation.BATCH_RULE); everything else lives in struct fields indexed by
member and read by name in the kernels: ``st.par[b].k_p`` (reals),
``st.ipar[b].mode`` (integers), per side and node along it ``st.bc[b, side, n].c1``
(taichi_mas.boundary), and per source and obstacle slot
``st.src[b, k].t_on`` / ``st.src_flag[b, k].ends``, ``st.ob[b, o].radius`` /
``st.ob_flag[b, o].used``. A new value is data, so it never recompiles a
kernel.

Reals and integers sit in separate structs so that every field tree holds
elements of one size (Taichi's SPIR-V backend does not 8-byte-align an f64
placed after a 4-byte member; see fields.py). Each struct is declared once
below as its member names; its type, its column layout in the NumPy table
that :func:`member_tables` fills and ``engine.upload`` loads, all come from
that one declaration, so no index is ever written by hand.

"None" is a flag, never a huge number: a source without t_off has
``ends = 0``; an obstacle slot that a member with fewer obstacles leaves
empty has ``used = 0``.
"""


import enum

import numpy as np
import taichi as ti

from .boundary import SIDES, closed, conditions


class Mode(enum.IntEnum):
    """control.mode (docs/model.md §8), as ``ipar[b].mode``."""

    CVT = 0
    UNIFORM = 1
    UNCONTROLLED = 2


class Overflow(enum.IntFlag):
    """Bits of State.overflow[b]: a Gabriel storage bound was exceeded (voronoi.*)."""

    NEIGHBOURS = 1  # a robot has more than max_neighbours Gabriel neighbours
    OVERLAP = 2  # a sensor lies in more than max_overlap cells


MODES = {m.name.lower(): int(m) for m in Mode}
X0, X1, Y0, Y1 = range(4)

# --- the declarations: member names, each a scalar ------------------------------
REAL = (
    "k",  # diffusivity [length^2/s]
    "dt",  # control step [s]
    "dt_s",  # field substep dt / substeps [s]
    "hx", "hy",  # node spacing [length]
    "lx", "ly",  # domain size [length]
    "k_p", "k_v", "a_max",  # robot PD gains and acceleration bound
    "k_c",  # release gain K_c
    "rho_0", "eta",  # obstacle avoidance range and gain
    "noise_std",  # sensor noise standard deviation
    "safe_min", "safe_max",  # the safe band of a reading
    "walls_open",  # 1.0 where some boundary node passes mass (not all Robin with C1 = C2 = 0), else 0.0
)
INT = (
    "mode",  # Mode
    "react_step",  # first control step the robots act in
    "period_steps",  # control steps between cell updates
    "noise_seed",
    "own_release",  # 1: the release rates come from a controller of the user's (controllers.Hook), not the law
)
SOURCE = ("a0", "decay", "t_on", "t_off", "speed")  # [mass/s], [1/s], [s], [s], [length/s]
SOURCE_FLAG = ("exp_profile", "ends")  # profile "exp"; t_off is finite
# per side (SIDES order) and node along it (j on an x side, i on a y side):
# its constants, and its type as 1.0 (Dirichlet) or 0.0 (Robin), an f64
# beside them so that one struct holds a node's condition (docs/model.md §3)
BOUNDARY = ("c", "c1", "c2", "dirichlet")
OBSTACLE = ("speed", "radius")  # [length/s], [length]
OBSTACLE_FLAG = ("used",)  # this member has an obstacle in the slot


def struct_type(decl, dtype):
    """Scalar members only: Taichi's SPIR-V cannot index a vector member at
    run time, so what varies by an index (a side) is an axis of the field."""
    return ti.types.struct(**{n: dtype for n in decl})


def columns(decl) -> dict[str, int]:
    """name -> its column in the NumPy table of a declaration."""
    return {n: c for c, n in enumerate(decl)}


def layout(decl) -> tuple[tuple[str, int], ...]:
    """(name, column) of every member."""
    return tuple(columns(decl).items())


def width(decl) -> int:
    return len(decl)


# (declaration, element type) of every struct field of a State
STRUCTS = {"par": (REAL, ti.f64), "ipar": (INT, ti.i32), "src": (SOURCE, ti.f64),
           "src_flag": (SOURCE_FLAG, ti.i32), "ob": (OBSTACLE, ti.f64), "ob_flag": (OBSTACLE_FLAG, ti.i32),
           "bc": (BOUNDARY, ti.f64)}


class Table:
    """A NumPy table (leading shape, columns) of one declaration, written by name."""

    def __init__(self, decl, lead: tuple[int, ...], dtype):
        self.cols = columns(decl)
        self.a = np.zeros(tuple(lead) + (width(decl),), dtype=dtype)

    def __setitem__(self, key, value):
        """table[b, name] or table[(b, k), name] = value."""
        idx, name = key
        idx = idx if isinstance(idx, tuple) else (idx,)
        self.a[idx + (self.cols[name],)] = value


def member_tables(sc, real: Table, ints: Table, bc: Table, b: int) -> None:
    """Row b of the par, ipar and bc tables, from one scenario."""
    real[b, "k"] = sc.diffusion.k
    real[b, "dt"] = sc.time.dt
    real[b, "dt_s"] = sc.time.dt / sc.substeps
    real[b, "hx"], real[b, "hy"] = sc.hx, sc.hy
    real[b, "lx"], real[b, "ly"] = sc.grid.Lx, sc.grid.Ly
    for k, name in enumerate(SIDES):
        rows = np.array(conditions(sc, name), dtype=np.float64)  # (nodes, 4): Dirichlet flag 1.0/0.0, C, C1, C2
        at = (b, k, slice(0, len(rows)))
        bc[at, "dirichlet"], bc[at, "c"], bc[at, "c1"], bc[at, "c2"] = rows.T
    real[b, "walls_open"] = 0.0 if closed(sc) else 1.0
    r = sc.robots
    real[b, "k_p"], real[b, "k_v"], real[b, "a_max"] = r.k_p, r.k_v, r.a_max
    real[b, "k_c"] = sc.control.K_c
    real[b, "rho_0"], real[b, "eta"] = sc.avoidance.rho_0, sc.avoidance.eta
    real[b, "noise_std"] = sc.sensors.noise_std
    real[b, "safe_min"], real[b, "safe_max"] = sc.sensors.safe_min, sc.sensors.safe_max
    ints[b, "mode"] = MODES[sc.control.mode]
    ints[b, "react_step"] = sc.react_step
    ints[b, "period_steps"] = sc.period_steps
    ints[b, "noise_seed"] = sc.sensors.noise_seed


@ti.func
def load(f: ti.template(), a: ti.template(), decl: ti.template()):
    """Struct field f (any shape) = the NumPy table a (f's shape, columns):
    one loop over the elements, every member written in it. Kept this short
    because Taichi rebuilds a kernel's IR at every start, even from its
    offline cache, at a cost per statement."""
    for idx in ti.grouped(f.get_member_field(decl[0])):
        for name, c in ti.static(layout(decl)):
            f.get_member_field(name)[idx] = a[idx, c]
