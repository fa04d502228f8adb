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
