"""A Simulation's state is its own: a second one of the same shape never
reads or advances the first's fields behind its back."""

import numpy as np
import pytest

from taichi_mas import config
from taichi_mas.simulation import Simulation, SimulationError

PAPER = "configs/paper_icma05.toml"


def test_two_live_simulations_of_one_shape():
    first = Simulation(config.load(PAPER, ["time.T=0.3"]))
    first.advance(100)
    mine = first.field(0).copy()
    second = Simulation(config.load(PAPER, ["time.T=0.3", "control.K_c=0.5"]))  # same shape: shares fields
    assert second.shape == first.shape
    second.advance(150)
    # every view and every step of the first refuses, naming the cause and the fix
    for use in (lambda: first.field(0), lambda: first.fields(), lambda: first.robots(), lambda: first.readings(),
                lambda: first.labels(), lambda: first.observe(), lambda: first.advance(1),
                lambda: first.set_robot_positions(np.zeros((1, 4, 2)))):
        with pytest.raises(SimulationError, match="no longer owns its fields.*reset"):
            use()
    assert not np.array_equal(second.field(0), mine)
    # reset() takes the fields back and starts again: the same run as a fresh one
    first.reset()
    first.run()
    fresh = Simulation(config.load(PAPER, ["time.T=0.3"])).run()
    assert np.array_equal(first.series(0)[-1], fresh.series(0)[-1])
    with pytest.raises(SimulationError):
        second.field(0)
