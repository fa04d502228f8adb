"""End to end against an independent NumPy implementation (taichi_mas.reference).

The reference is written from docs/model.md with array slicing and Python loops;
no kernel code is shared with the engine except the set-up geometry. Over a
whole paper run the two agree to accumulated round-off (2.6e-15 relative on
the sum of readings, 2.2e-16 on positions, measured with fast-math off): the
reductions sum in different orders. The tolerance, 1e-12, still catches any
change of the physics (a wrong ghost factor or release law moves these
numbers by > 1e-4).
"""

import numpy as np
import pytest

from taichi_mas import config, engine, reference
from taichi_mas.simulation import Simulation


@pytest.mark.parametrize("mode", ["cvt", "uniform"])
def test_paper_run_matches_numpy_reference(mode):
    sc = config.load("configs/paper_icma05.toml", [f"control.mode={mode}"])
    ref = reference.run(sc)
    rows = Simulation(sc).run().series()
    np.testing.assert_allclose(rows[:, engine.C_SUM], ref["sensor_sum"], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(rows[:, engine.C_MASS], ref["mass"], rtol=1e-12, atol=1e-16)
    # counts of safe sensors are equal (compared as counts: the fraction is a division)
    np.testing.assert_array_equal(np.rint(rows[:, engine.C_SAFE] * 841), np.rint(ref["safe_fraction"] * 841))
    for r in range(sc.n_robots):
        base = engine.N_BASE + engine.N_PER_ROBOT * r
        np.testing.assert_allclose(rows[:, base + engine.R_X], ref["pos"][:, r, 0], atol=1e-12)
        np.testing.assert_allclose(rows[:, base + engine.R_Y], ref["pos"][:, r, 1], atol=1e-12)
        np.testing.assert_allclose(rows[:, base + engine.R_U], ref["release"][:, r], rtol=1e-12, atol=1e-16)
