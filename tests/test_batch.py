"""A batch of B scenarios is B independent runs: member by member, bit for bit.

Every member's parameters live in its own elements of the parameter structs and its own
slices of the fields, and every sum inside a member runs in a fixed serial
order, so batching may change nothing: the expected values here are the
single runs themselves, compared with ``np.array_equal`` (no tolerance).
"""

import numpy as np
import pytest

from taichi_mas import config
from taichi_mas.simulation import Simulation

# One shape for every member (21 x 21, 17 x 17 off-node sensors, 4 robots,
# 1 source, 1 obstacle); T covers several control periods after t_react.
BASE = {
    "grid": {"nx": 21, "ny": 21},
    "time": {"T": 0.6, "dt": 0.002},
    "sources": [{"strength": 0.022, "profile": "exp", "decay": 1.0, "position": [0.75, 0.35]}],
    "sensors": {"layout": "mesh", "nx": 17, "ny": 17, "x_range": [0.07, 0.93], "y_range": [0.07, 0.93]},
    "robots": {"layout": "list", "positions": [[0.33, 0.33], [0.33, 0.66], [0.66, 0.33], [0.66, 0.66]],
               "t_react": 0.2},
    "control": {"mode": "cvt", "K_c": 0.5, "period": 0.1},
    "obstacles": [{"waypoints": [[0.8, 0.03], [0.8, 1.0]], "speed": 0.3}],
    "render": {"enabled": False},
}

# each member differs from the first in one kind of per-member parameter
MEMBERS = {
    "base": [],
    "K_c": ["control.K_c=0.2"],
    "source": ["sources.0.strength=0.05", "sources.0.position=[0.3, 0.6]"],
    "robots": ["robots.positions=[[0.2, 0.2], [0.2, 0.8], [0.8, 0.2], [0.7, 0.7]]"],
    "obstacle speed": ["obstacles.0.speed=0.6"],
    "noise": ["sensors.noise_std=0.002", "sensors.noise_seed=7"],
    "noise seed": ["sensors.noise_std=0.002", "sensors.noise_seed=8"],
    "boundary": ["boundary.x0.C1=0.01", "boundary.y1.C2=-0.5", "boundary.x1.type=dirichlet",
                 "boundary.x1.C=0.003"],
    "segments": ["boundary.x1.segments=[{range = [0.2, 0.5], type = 'dirichlet', C = 0.0}]",
                 "boundary.y0.segments=[{range = [0.0, 0.3], type = 'robin', C1 = 0.02, C2 = -0.2}]"],
    "uniform": ["control.mode=uniform"],
    "uncontrolled": ["control.mode=uncontrolled"],
    "gains and t_react": ["robots.t_react=0.3", "robots.k_p=5.0", "robots.k_v=2.0"],
}


def members(engine: str, T: float):
    base = {**BASE, "time": {**BASE["time"], "T": T}, "run": {"engine": engine}}
    return [config.from_dict(base, ov, source=f"<{name}>") for name, ov in MEMBERS.items()]


@pytest.mark.parametrize("engine, T", [("fused", 0.6), ("parallel", 0.3), ("gpu", 0.3)])
def test_batch_equals_single_runs(engine, T):
    scs = members(engine, T)
    batch = Simulation(scs).run()
    assert batch.engine == engine and batch.shape.B == len(scs)
    b_rows = [batch.series(b) for b in range(len(scs))]
    b_fields = batch.fields()
    b_pos = batch.robots()["pos"]
    for b, (name, sc) in enumerate(zip(MEMBERS, scs)):
        single = Simulation(sc).run()
        rows = single.series(0)
        assert rows.shape == b_rows[b].shape == (sc.n_steps + 1, b_rows[b].shape[1])
        # d_obs is NaN where there is no obstacle; none here, but NaN == NaN is meant
        assert np.array_equal(rows, b_rows[b], equal_nan=True), \
            f"{name}: first differing row {np.argwhere(rows != b_rows[b])[0]}"
        assert np.array_equal(single.field(0), b_fields[b]), name
        assert np.array_equal(single.robots()["pos"][0], b_pos[b]), name
        if b:
            # the parameter took effect, so the equality above says something
            assert not np.array_equal(rows, b_rows[0]), f"{name} ran the same as the base member"


def test_chunked_run_equals_one_launch():
    # Simulation picks the rows per launch from the batch size (a memory
    # budget), so a sweep's numbers must not depend on it: the state between
    # launches is the whole state.
    sc = members("fused", 0.6)[5]  # noisy readings: the step counter matters too
    whole = Simulation(sc, chunk_steps=sc.n_steps).run().series(0)
    chunked = Simulation(sc, chunk_steps=7).run().series(0)
    assert np.array_equal(whole, chunked, equal_nan=True)
