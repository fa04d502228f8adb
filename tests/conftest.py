import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session", autouse=True)
def taichi_f64():
    """One Taichi runtime for the whole session (f64 unless a test re-inits)."""
    from taichi_mas import runtime

    runtime.init("cpu", "f64")
    yield


@pytest.fixture
def f32():
    """Switch to f32 for one test, back to f64 after."""
    from taichi_mas import runtime

    runtime.init("cpu", "f32")  # a new runtime: every cache of fields is cleared
    yield
    runtime.init("cpu", "f64")


SAVE = """
import sys
from taichi_mas import checkpoint, config, runtime
from taichi_mas.simulation import Simulation
runtime.init("cpu", "f64")
sc = config.load(sys.argv[1], sys.argv[4:])
sim = Simulation(sc)
sim.advance(int(sys.argv[3]))
checkpoint.save(sys.argv[2], sim, [], {"config_sha256": "-", "ran_on": runtime.current().arch, "engine": sim.engine})
"""


def save_in_another_process(config_path, out, steps: int, keys) -> None:
    """Run config_path (with --set keys) for `steps` steps in a fresh Python
    process and save its checkpoint to out: what a resumed run in this
    process starts from."""
    import subprocess
    import sys

    subprocess.run([sys.executable, "-c", SAVE, str(config_path), str(out), str(steps), *keys], check=True,
                   timeout=300)
