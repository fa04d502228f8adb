"""Per-member parameter tables.

A batch of B scenarios shares shapes (grid, sensors, robot count, substeps);
everything else differs per member and lives in two tables indexed
``[b, NAME]``: ``P`` (f64) and ``IP`` (i32). Kernels read them by these
compile-time indices, so a new value never recompiles anything.
"""

from __future__ import annotations

import math

import numpy as np

# --- real parameters (P) ---------------------------------------------------
K = 0  # diffusivity k
DT = 1  # control step dt
DT_S = 2  # field substep dt/s
HX, HY = 3, 4
LX, LY = 5, 6
# boundary constants: side s in (x0, x1, y0, y1) -> BC_C + 3*s, BC_C1 + 3*s, BC_C2 + 3*s
BC_C, BC_C1, BC_C2 = 7, 8, 9  # 7..18
K_P, K_V, A_MAX = 19, 20, 21
K_C = 22
RHO_0, ETA = 23, 24
NOISE_STD = 25
SAFE_MIN, SAFE_MAX = 26, 27
N_P = 28

# --- integer parameters (IP) ------------------------------------------------
BC_DIRICHLET = 0  # side s: IP[b, BC_DIRICHLET + s] = 1 for a Dirichlet side; 0..3
MODE = 4  # 0 cvt, 1 uniform, 2 uncontrolled
REACT_STEP = 5
PERIOD_STEPS = 6
NOISE_SEED = 7
N_IP = 8

MODE_CVT, MODE_UNIFORM, MODE_UNCONTROLLED = 0, 1, 2  # IP[b, MODE]: control.mode
MODES = {"cvt": MODE_CVT, "uniform": MODE_UNIFORM, "uncontrolled": MODE_UNCONTROLLED}
# bits of State.overflow[b]: a Gabriel storage bound was exceeded (voronoi.*)
OVERFLOW_NEIGHBOURS = 1  # a robot has more than max_neighbours Gabriel neighbours
OVERFLOW_OVERLAP = 2  # a sensor lies in more than max_overlap cells
SIDES = ("x0", "x1", "y0", "y1")
PROFILE = {"constant": 0, "exp": 1}

# source table columns: strength, profile, decay, t_on, t_off, speed
S_A0, S_PROFILE, S_DECAY, S_TON, S_TOFF, S_SPEED = range(6)
N_S = 6
BIG = 1e300  # stands for t_off = inf in the tables


def member_tables(sc) -> tuple[np.ndarray, np.ndarray]:
    """The P and IP rows of one scenario."""
    P = np.zeros(N_P)
    IP = np.zeros(N_IP, dtype=np.int32)
    P[K] = sc.diffusion.k
    P[DT] = sc.time.dt
    P[DT_S] = sc.time.dt / sc.substeps
    P[HX], P[HY] = sc.hx, sc.hy
    P[LX], P[LY] = sc.grid.Lx, sc.grid.Ly
    for s, name in enumerate(SIDES):
        side = getattr(sc.boundary, name)
        P[BC_C + 3 * s], P[BC_C1 + 3 * s], P[BC_C2 + 3 * s] = side.C, side.C1, side.C2
        IP[BC_DIRICHLET + s] = side.type == "dirichlet"
    r = sc.robots
    P[K_P], P[K_V], P[A_MAX] = r.k_p, r.k_v, r.a_max
    P[K_C] = sc.control.K_c
    P[RHO_0], P[ETA] = sc.avoidance.rho_0, sc.avoidance.eta
    P[NOISE_STD] = sc.sensors.noise_std
    P[SAFE_MIN], P[SAFE_MAX] = sc.sensors.safe_min, sc.sensors.safe_max
    IP[MODE] = MODES[sc.control.mode]
    IP[REACT_STEP] = sc.react_step
    IP[PERIOD_STEPS] = sc.period_steps
    IP[NOISE_SEED] = sc.sensors.noise_seed
    return P, IP


def _finite(x: float) -> float:
    return x if math.isfinite(x) else BIG
