import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


def _wants_f32(item) -> bool:
    """The test runs in f32: it takes the f32 fixture, or is the f32 case of a precision parameter."""
    callspec = getattr(item, "callspec", None)
    return "f32" in item.fixturenames or (callspec is not None and callspec.params.get("precision") == "f32")


def pytest_collection_modifyitems(items):
    """The f32 tests last, in their order: each switch of precision starts a
    new Taichi runtime, which frees every field and so recompiles every
    kernel the next tests meet. Run in between, each f32 test cost its
    successors seconds of compiling that one switch at the end avoids."""
    items.sort(key=_wants_f32)  # a stable sort: each group keeps its order


@pytest.fixture(scope="session", autouse=True)
def taichi_f64():
    """One Taichi runtime for the whole session (f64 unless a test re-inits)."""
    from taichi_mas import runtime

    runtime.init("cpu", "f64")
    yield


@pytest.fixture(autouse=True)
def in_f64_unless_f32(request):
    """Every test that does not ask for f32 runs in an f64 CPU runtime: the
    same runtime as long as no test changed it (runtime.ensure)."""
    if not _wants_f32(request.node):
        from taichi_mas import runtime

        rt = runtime.current()
        if (rt.precision, rt.requested_arch, rt.seed, rt.fast_math) != ("f64", "cpu", 0, False):
            runtime.init("cpu", "f64")
    yield


@pytest.fixture
def f32():
    """An f32 CPU runtime for this test; the next f32 test keeps it (the f32
    tests run last, pytest_collection_modifyitems)."""
    from taichi_mas import runtime

    rt = runtime.current()
    if (rt.precision, rt.requested_arch, rt.seed, rt.fast_math) != ("f32", "cpu", 0, False):
        runtime.init("cpu", "f32")  # a new runtime: every cache of fields is cleared
    yield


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
