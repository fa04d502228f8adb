"""The cases of the Vulkan lane, run on one arch; results to an .npz file.

    python tests/vulkan_lane.py ARCH OUT.npz

tests/test_vulkan.py runs it on vulkan and on cpu, in fresh processes, and
compares. Every case uses run.engine = "auto": the GPU driver on Vulkan, the
fused or parallel driver on the CPU, so the lane compares the drivers a user
gets on each.
"""

import sys
import time
from pathlib import Path

import numpy as np

from taichi_mas import config, runtime
from taichi_mas.simulation import Simulation

PAPER = "configs/paper_icma05.toml"
LARGE = "configs/large_4096.toml"
SKEWED = str(Path(__file__).with_name("data") / "skewed.toml")
CASES = {
    "paper_exact": ("f64", []),
    "paper_gabriel_noise": ("f64", ["voronoi.model=gabriel", "sensors.noise_std=0.01", "sensors.noise_seed=2"]),
    "grid_256": ("f64", ["grid.nx=256", "grid.ny=256", "time.T=0.3", "robots.t_react=0.1"]),
    "paper_f32": ("f32", []),
    # 90,000 sensors: more than a thread could loop over on lavapipe (65,535
    # iterations), so the sort by cell must be parallel to come out right
    "sensors_300": ("f64", ["sensors.nx=300", "sensors.ny=300", "time.T=1.0"]),
    # just under drivers.gpu.serial_iterations' bound for lavapipe's 65,535
    # iterations a thread (61,640, the Gabriel neighbour search of 230
    # robots), with the actuators' shares sorted by node: were the bound too
    # low, this would be cut short on lavapipe and disagree with the CPU
    "bound_gabriel": ("f64", ["voronoi.model=gabriel", "robots.layout=random", "robots.count=230", "robots.seed=3",
                              "time.T=1.0"]),
    # a column of sensors sweeping beside a static mesh (taichi_mas/mobile.py; the CPU takes the parallel driver)
    "moving_sensors": ("f64", ["time.T=1.0", "sensors.nx=8", "sensors.ny=8",
                               "sensors.groups=[{nx=1, ny=15, x_range=[0.05, 0.05], y_range=[0.05, 0.75], "
                               "waypoints=[[0.9, 0.05], [0.9, 0.2]], speed=1.2}]"]),
    # past Vulkan's 65,535 workgroups a dispatch on every per-node and
    # per-sensor loop (4.2 M nodes, 1 M sensors; lavapipe's workgroups of 8
    # hold 524,280): the chunked loops of taichi_mas/fields.py, three control steps
    "dispatch_2048": ("f64", ["grid.nx=2048", "grid.ny=2048", "robots.count=64", "sensors.stride=2",
                              "robots.t_react=0", "control.period=0.001", "time.T=0.003"], LARGE),
    # a 37 x 23 grid, Robin walls with C1, C2 != 0, Dirichlet segments, an overdosed start
    # (tests/data/skewed.toml): also compared with the NumPy reference (tests/test_reference.py)
    "skewed": ("f64", [], SKEWED),
}
BATCH = [[], ["control.K_c=0.2", "boundary.x1.segments=[{range = [0.2, 0.5], type = 'dirichlet', C = 0.0}]"], ["sensors.noise_std=0.005", "sensors.noise_seed=4"], ["control.mode=uniform"]]


def main(arch: str, out: str) -> int:
    res = {}
    for name, (precision, sets, *path) in CASES.items():
        runtime.init(arch, precision)
        t0 = time.perf_counter()
        sim = Simulation(config.load(path[0] if path else PAPER, sets + ["render.enabled=false"])).run()
        res[f"{name}/series"] = sim.series(0)
        res[f"{name}/field"] = sim.field(0)
        res[f"{name}/engine"] = np.array(sim.engine)
        print(f"{arch} {name}: {sim.engine} driver, {time.perf_counter() - t0:.1f} s", flush=True)
    runtime.init(arch, "f64")
    batch = Simulation([config.load(PAPER, s + ["render.enabled=false", "time.T=2.0"]) for s in BATCH]).run()
    for b in range(len(BATCH)):
        res[f"batch{b}/series"] = batch.series(b)
        res[f"batch{b}/field"] = batch.field(b)
    print(f"{arch} batch of {len(BATCH)}: {batch.engine} driver", flush=True)
    # a frame of the renderer (3D view, top view, overlays) from one field, the same on both arches
    from taichi_mas.render.raster import render_frame

    sc = config.load(PAPER, [])
    x, y = np.meshgrid(np.linspace(0, 1, sc.grid.nx), np.linspace(0, 1, sc.grid.ny), indexing="ij")
    rho = np.exp(-((x - 0.7) ** 2 + (y - 0.4) ** 2) / 0.02) - 0.2 * np.exp(-((x - 0.2) ** 2 + (y - 0.7) ** 2) / 0.01)
    data = {"rho": rho, "pos": np.array([[0.3, 0.3], [0.6, 0.7], [0.8, 0.2], [0.25, 0.8]]), "t": 1.5,
            "obstacles": np.array([[0.5, 0.5]]), "sources": np.array([[0.7, 0.4]])}
    res["frame"] = render_frame(data, sc, text=False)
    print(f"{arch} frame {res['frame'].shape}", flush=True)
    # the field view of a large grid's field (aggregated pixels, dots, cell edges), likewise
    from taichi_mas.render import fieldview

    fsc = config.load(PAPER, ["render.view='field'", "grid.nx=1500", "grid.ny=1200", "render.width=640",
                              "render.height=512"])
    x, y = np.meshgrid(np.linspace(0, 1, 1500), np.linspace(0, 1, 1200), indexing="ij")
    big = np.exp(-((x - 0.7) ** 2 + (y - 0.4) ** 2) / 2e-6) - 0.2 * np.exp(-((x - 0.2) ** 2 + (y - 0.7) ** 2) / 0.01)
    res["field_frame"] = fieldview.render_frame({**data, "rho": big, "release": np.array([0.0, 1e-3, 2e-3, 4e-3]),
                                                 "inside": np.array([False, True, False, False])}, fsc, text=False)
    res["field_agg"] = fieldview.get_renderer(fieldview.layout_of(fsc)).view.to_numpy()
    print(f"{arch} field-view frame {res['field_frame'].shape}", flush=True)
    # the portable exp, log and cos (what Vulkan's kernels use) on this arch
    import test_fmath

    x = test_fmath._cases(np.random.default_rng(7))
    for k, name in enumerate(["exp", "log", "cos"]):
        res[f"fmath/{name}/x"] = x[name]
        res[f"fmath/{name}"] = np.empty_like(x[name])
        test_fmath._apply(k, x[name], res[f"fmath/{name}"])
    np.savez(out, **res)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).parent))  # for test_fmath's cases
    sys.exit(main(*sys.argv[1:]))
