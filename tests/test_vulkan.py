"""The Vulkan lane: the same cases on a Vulkan device and on the CPU, compared.

(TAICHI_MAS_LANE_ARCH=cuda makes it the CUDA lane of the device check.)

Runs wherever a Vulkan device exists (CI installs Mesa's CPU driver,
lavapipe, in .ci/run), and skips, saying why, elsewhere. Each arch runs
tests/vulkan_lane.py in a fresh process: the paper with exact cells, with
Gabriel cells and sensor noise, a 256^2 grid (the parallel driver's size on
the CPU), the paper in f32, 300^2 sensors (more than one thread could sort
on lavapipe), 230 robots with Gabriel cells (just under the GPU driver's
bound for lavapipe's per-thread iterations, the actuators' shares sorted by
node), a 2048^2 field with 1 M sensors and 64 robots (past Vulkan's
dispatch limit on every per-node and per-sensor loop), a batch of four
members, tests/data/skewed.toml (Robin and Dirichlet
walls on a 37 x 23 grid, also compared with the NumPy reference), one
rendered frame of the paper's view and one of the field view.
On Vulkan every case runs the GPU driver; on the CPU the fused or parallel
driver, so the comparison crosses backend and driver.

Bounds:
- f64: the sensor sum within 1e-12 of its peak, robot paths within 1e-12
  (domain units), the field within 1e-12 of its largest value. Measured on
  lavapipe: 3.3e-14, 1.7e-15 and 1.5e-14 (the two drivers group sums
  differently and Vulkan's exp/log/cos are taichi_mas/fmath.py's, 1 ulp from
  the CPU's).
- f32: every substep is a convex combination of neighbours (stability
  number <= 0.45 < 1/2), so it does not amplify a difference, and each adds
  at most a few roundings per node; after N substeps two backends that round
  differently stay within 4 N eps32 of the field's scale. The paper has
  N = 2500 substeps, so 4 * 2500 * 2^-24 = 6e-4 of the peak bounds the sensor
  sum and the field (measured: 6e-9 and 1e-7).
- the frame: identical pixels (measured: identical).
- every SPIR-V module the lane compiled passes spirv-val (where spirv-tools is
  installed; CI installs it).
"""

import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from taichi_mas import engine, vulkan
from taichi_mas.runtime import _has_library

# the lane's device backend: vulkan, or cuda for the device check (benchmarks/gpu_check.sh)
ARCH = os.environ.get("TAICHI_MAS_LANE_ARCH", "vulkan")
if ARCH == "cuda":
    pytestmark = pytest.mark.skipif(not _has_library("cuda"), reason="TAICHI_MAS_LANE_ARCH=cuda, but no libcuda here")
else:
    pytestmark = pytest.mark.skipif(
        not vulkan.devices(), reason="no Vulkan device here: the Vulkan lane needs one "
        "(apt-get install mesa-vulkan-drivers libvulkan1 gives Mesa's CPU driver; CI installs it)")

LANE = Path(__file__).with_name("vulkan_lane.py")
EPS32 = 2.0 ** -24
PAPER_SUBSTEPS = 2500
SPIRV_MAGIC = struct.pack("<I", 0x07230203)


@pytest.fixture(scope="module")
def lane(tmp_path_factory):
    d = tmp_path_factory.mktemp("lane")
    out = {}
    procs = {}
    # both at once: each spends most of its time compiling, on one core
    for arch in (ARCH, "cpu"):
        env = dict(os.environ, MPLBACKEND="Agg")
        if arch == ARCH:  # a cache of its own, so that every module it compiles is there to validate
            env["TI_OFFLINE_CACHE_FILE_PATH"] = str(d / "cache")
        procs[arch] = subprocess.Popen([sys.executable, str(LANE), arch, str(d / f"{arch}.npz")], env=env,
                                       stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for arch, p in procs.items():
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-3000:]
        out["device" if arch == ARCH else "cpu"] = dict(np.load(d / f"{arch}.npz"))
    out["cache"] = d / "cache"
    return out


def _cases(lane):
    return sorted({k.split("/")[0] for k in lane["cpu"] if k.endswith("/series")})


def _paths(n_robots):
    return [engine.N_BASE + engine.N_PER_ROBOT * r + k for r in range(n_robots) for k in (engine.R_X, engine.R_Y)]


def test_the_lane_ran_the_gpu_driver_on_the_device(lane):
    for name in ("paper_exact", "paper_gabriel_noise", "grid_256", "paper_f32", "skewed"):
        assert str(lane["device"][f"{name}/engine"]) == "gpu"
        assert str(lane["cpu"][f"{name}/engine"]) in ("fused", "parallel")
    assert str(lane["cpu"]["grid_256/engine"]) == "parallel"


@pytest.mark.parametrize("name", ["paper_exact", "paper_gabriel_noise", "grid_256", "batch0", "batch1", "batch2",
                                  "batch3", "paper_f32", "sensors_300", "bound_gabriel", "moving_sensors", "dispatch_2048",
                                  "skewed"])
def test_vulkan_agrees_with_the_cpu(lane, name):
    a, b = lane["cpu"][f"{name}/series"], lane["device"][f"{name}/series"]
    fa, fb = lane["cpu"][f"{name}/field"], lane["device"][f"{name}/field"]
    tol = 4 * PAPER_SUBSTEPS * EPS32 if name.endswith("f32") else 1e-12
    assert a.shape == b.shape
    peak = np.max(np.abs(a[:, engine.C_SUM]))
    assert np.max(np.abs(a[:, engine.C_SUM] - b[:, engine.C_SUM])) <= tol * peak
    n_robots = (a.shape[1] - engine.N_BASE) // engine.N_PER_ROBOT
    assert np.max(np.abs(a[:, _paths(n_robots)] - b[:, _paths(n_robots)])) <= tol
    assert np.max(np.abs(fa - fb)) <= tol * np.max(np.abs(fa))


def test_the_gpu_driver_on_the_device_matches_the_numpy_reference(lane):
    # the skewed scenario as tests/test_reference.py runs it on the CPU, within the same bounds
    # (the portable exp of the initial Gaussian and the source, 1 ulp from NumPy's, adds a few eps
    # of F to the field and of the source's mass: far inside them)
    from test_reference import SKEWED, assert_matches_reference, run_reference

    from taichi_mas import config

    sc = config.load(SKEWED, ["render.enabled=false"])
    ref, scale = run_reference(sc)
    assert str(lane["device"]["skewed/engine"]) == "gpu"
    assert_matches_reference(sc, lane["device"]["skewed/series"], lane["device"]["skewed/field"], ref, scale)


@pytest.mark.parametrize("name", ["exp", "log", "cos"])
def test_portable_functions_on_the_device_are_within_one_ulp(lane, name):
    from test_fmath import ulps

    x, got = lane["device"][f"fmath/{name}/x"], lane["device"][f"fmath/{name}"]
    assert ulps(got, getattr(np, name)(x)).max() <= 1.0


def test_a_rendered_frame_is_the_cpu_s(lane):
    np.testing.assert_array_equal(lane["device"]["frame"], lane["cpu"]["frame"])


def test_a_field_view_frame_is_the_cpu_s(lane):
    """The field view draws on the device too: its aggregated pixels are the
    CPU's exactly, and the frame nearly so. Measured on lavapipe: 2 of
    327,680 pixels differ, both inside a sensor's dot, where overlays meet
    and their antialiased coverage (8 bits, from f64 distances) rounds
    differently on the two arches."""
    dev, cpu = lane["device"]["field_frame"], lane["cpu"]["field_frame"]
    assert dev.shape == cpu.shape
    assert np.count_nonzero(np.any(dev != cpu, axis=-1)) <= 1e-4 * dev.shape[0] * dev.shape[1]
    assert np.array_equal(lane["device"]["field_agg"], lane["cpu"]["field_agg"])


def spirv_modules(cache: Path):
    """The SPIR-V modules in Taichi's offline cache files: each is stored as
    a little-endian u64 word count followed by the words (magic first)."""
    for f in sorted(cache.rglob("*.tic")):
        b = f.read_bytes()
        i = b.find(SPIRV_MAGIC)
        while i >= 8:
            n = struct.unpack("<Q", b[i - 8:i])[0]
            yield f.name, b[i:i + 4 * n]
            i = b.find(SPIRV_MAGIC, i + 4 * n)


def test_every_compiled_kernel_passes_spirv_val(lane, tmp_path):
    if ARCH != "vulkan":
        pytest.skip(f"{ARCH} compiles no SPIR-V")
    exe = shutil.which("spirv-val")
    if exe is None:
        pytest.skip("spirv-val not found (apt-get install spirv-tools; CI installs it)")
    mods = list(spirv_modules(lane["cache"]))
    assert len(mods) > 50, "the lane's offline cache holds too few SPIR-V modules: the cache format changed?"
    bad = []
    for k, (name, words) in enumerate(mods):
        p = tmp_path / f"{k}.spv"
        p.write_bytes(words)
        r = subprocess.run([exe, "--target-env", "vulkan1.2", str(p)], capture_output=True, text=True)
        if r.returncode:
            bad.append(f"{name}: {(r.stderr or r.stdout).strip().splitlines()[0]}")
    assert not bad, f"{len(bad)} of {len(mods)} modules rejected:\n" + "\n".join(bad[:10])


def test_an_interrupted_run_on_the_device_resumes_bit_for_bit(tmp_path):
    # a checkpoint reads back every field, of any rank and size, on the
    # device too (it once handed 3- and 4-D fields to a copy of 2-D rows,
    # and every Vulkan run crashed at its first checkpoint, 60 s in)
    env = {**os.environ, "MPLBACKEND": "Agg"}
    run = [sys.executable, "-m", "taichi_mas.cli", "run"]
    args = ["configs/paper_icma05.toml", "--arch", ARCH, "--no-render", "--quiet", "--set", "grid.nx=101",
            "--set", "grid.ny=101", "--set", "time.T=3", "--set", "run.checkpoint_every=0.3"]
    whole = subprocess.run([*run, *args, "--out", str(tmp_path / "whole")], capture_output=True, text=True, env=env)
    assert whole.returncode == 0, whole.stderr[-2000:]
    cut = tmp_path / "cut"
    p = subprocess.Popen([*run, *args, "--out", str(cut)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=env)
    while not (cut / "checkpoint.pkl").exists() and p.poll() is None:
        time.sleep(0.02)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err[-2000:]
    r = subprocess.run([*run, "--resume", str(cut), "--quiet"], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (cut / "series.csv").read_bytes() == (tmp_path / "whole" / "series.csv").read_bytes()
