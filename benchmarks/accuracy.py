"""The accuracy figures quoted in docs/performance.md (section Accuracy).

    .venv/bin/python benchmarks/accuracy.py

Prints: the trapezoid-mass drift with zero-flux walls (f64 and f32), the
Robin-flux mass balance error, the paper source's mass against
(20/900)(1 - e^-t), and the heat-kernel L2 errors at h = 1/32, 1/64, 1/128
with the fitted spatial order.
"""

import math

import numpy as np

from taichi_mas import config, runtime


def mass_drift(precision):
    runtime.init("cpu", precision)
    from taichi_mas.simulation import Simulation

    sc = config.from_dict({"sensors": {"layout": "none"}, "time": {"T": 5.0},
                           "initial": {"type": "gaussian", "center": [0.3, 0.6], "sigma": 0.1}})
    m = Simulation(sc).run().series()[:, 1]
    return float(np.max(np.abs(m - m[0])) / m[0]), sc.n_steps


def main():
    for prec in ("f64", "f32"):
        d, n = mass_drift(prec)
        print(f"zero-flux mass drift, {prec}, {n} steps of the 31x31 grid: max |M(t)-M(0)|/M(0) = {d:.3e}"
              + (f"  (bound n*2^-24 = {n * 2.0 ** -24:.3e})" if prec == "f32" else ""))
    runtime.init("cpu", "f64")
    from taichi_mas.simulation import Simulation

    sc = config.from_dict({"sensors": {"layout": "none"}, "time": {"T": 5.0},
                           "boundary": {"x1": {"type": "robin", "C1": 0.7}}})
    rows = Simulation(sc).run().series()
    exact = 0.01 * 0.7 * 1.0 * rows[:, 0]
    print(f"Robin flux C1 = 0.7 on x = 1: max |M - k C1 L t| / M(T) = {np.max(np.abs(rows[:, 1] - exact)) / exact[-1]:.3e}")
    A0 = 20 / 900
    sc = config.from_dict({"sensors": {"layout": "none"}, "time": {"T": 5.0},
                           "sources": [{"strength": A0, "profile": "exp", "position": [0.75, 0.35]}]})
    rows = Simulation(sc).run().series()
    err = rows[:, 1] - A0 * (1 - np.exp(-rows[:, 0]))
    print(f"paper source, M(t) - (20/900)(1-e^-t): max {err.max():.3e} (bound dt*A0*(1-e^-T) = "
          f"{0.002 * A0 * (1 - math.exp(-5)):.3e})")
    import sys
    sys.path.insert(0, "tests")
    from test_field import _gaussian_error

    hs, errs = zip(*[_gaussian_error(n) for n in (33, 65, 129)])
    order = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    print("heat kernel L2 errors: " + ", ".join(f"h=1/{round(1 / h)}: {e:.3e}" for h, e in zip(hs, errs))
          + f"; fitted order {order:.3f}")


if __name__ == "__main__":
    main()
