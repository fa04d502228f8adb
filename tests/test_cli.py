"""The command line: what a user typing `taichi-mas ...` sees, by subprocess."""

import json
import os
import shutil
import subprocess
import sys

import pytest

from taichi_mas import vulkan
from taichi_mas.runtime import _has_library

PAPER = "configs/paper_icma05.toml"
EXE = [sys.executable, "-m", "taichi_mas.cli"]
SHORT = ["--set", "time.T=0.01", "--no-render", "--quiet"]
VULKAN_GPUS = [d for d in vulkan.devices() if d[1] != "CPU"]


def cli(args, env=None, **kw):
    return subprocess.run(EXE + list(args), capture_output=True, text=True, env=env, **kw)


def with_env(how):
    env, args = dict(os.environ), []
    for h in how:
        if h.startswith("TI_ARCH="):
            env["TI_ARCH"] = h.split("=", 1)[1]
        else:
            args.append(h)
    return env, args


def test_ci_has_a_vulkan_device_and_spirv_val():
    # .ci/run installs Mesa's Vulkan driver and spirv-tools, so that the Vulkan
    # lane (tests/test_vulkan.py) runs in CI instead of skipping
    if not os.environ.get("CI"):
        pytest.skip("outside CI: the Vulkan lane runs with whatever driver this machine has")
    assert vulkan.devices(), "CI must install mesa-vulkan-drivers libvulkan1 (.ci/run)"
    assert shutil.which("spirv-val"), "CI must install spirv-tools (.ci/run)"


@pytest.mark.parametrize("how", [["--arch", "gpu"], ["TI_ARCH=gpu"], ["--arch", "gpu", "--precision", "f32"],
                                 ["TI_ARCH=cpu"], ["TI_ARCH=x64"]])
def test_arch_choice_never_crashes(tmp_path, how):
    # --arch gpu takes CUDA where its driver is, else a Vulkan GPU, else falls
    # back to the CPU with one warning (Taichi's own ti.gpu probe segfaults
    # without libcuda) that names a CPU Vulkan driver where there is one;
    # TI_ARCH takes our names and Taichi's, and is not left for Taichi to misread
    env, args = with_env(how)
    r = cli(["run", PAPER, *SHORT, "--out", str(tmp_path), *args], env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Traceback" not in r.stderr and "[Taichi] Starting" not in r.stdout
    if any("gpu" in h for h in how) and not _has_library("cuda") and not VULKAN_GPUS:
        assert r.stderr.count("running on the CPU") == 1, r.stderr
        assert ("llvmpipe" in r.stderr) == any("llvmpipe" in d[0] for d in vulkan.devices()), r.stderr


@pytest.mark.parametrize("how", [["--arch", "vulkan"], ["TI_ARCH=vulkan"]])
def test_vulkan_runs_where_a_device_exists(tmp_path, how):
    if not vulkan.devices():
        pytest.skip("no Vulkan device here (install mesa-vulkan-drivers libvulkan1 for Mesa's CPU driver)")
    env, args = with_env(how)
    r = cli(["run", PAPER, *SHORT, "--out", str(tmp_path), *args], env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Traceback" not in r.stderr and "warning" not in r.stderr.lower(), r.stderr
    info = json.loads((tmp_path / "run_info.json").read_text())
    assert info["arch"] == "vulkan" and vulkan.chosen()[0] in info["device"], info


def test_a_cpu_driver_on_vulkan_is_refused_in_one_line(tmp_path):
    if not vulkan.devices():
        pytest.skip("no Vulkan device here (install mesa-vulkan-drivers libvulkan1 for Mesa's CPU driver)")
    r = cli(["run", PAPER, *SHORT, "--out", str(tmp_path / "o"), "--arch", "vulkan", "--set", "run.engine=fused"])
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "run.engine" in lines[0] and '"gpu"' in lines[0], r.stderr
    assert not (tmp_path / "o").exists()  # the folder made for the run is gone again


def test_a_run_too_long_for_lavapipe_s_threads_is_refused_in_one_line(tmp_path):
    # lavapipe silently stops a thread after 65,535 loop iterations; with
    # 300 robots the Gabriel neighbour search of one robot is longer than that
    if not vulkan.is_lavapipe():
        pytest.skip("the Vulkan device here is not Mesa's CPU driver (lavapipe)")
    r = cli(["run", PAPER, *SHORT, "--set", "voronoi.model=gabriel", "--set", "robots.layout=random",
             "--set", "robots.count=300", "--out", str(tmp_path / "o"), "--arch", "vulkan"])
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "65,535 loop iterations" in lines[0] and "--arch cpu" in lines[0], r.stderr
    assert "robots.count" in lines[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("how", [["--arch", "vulkan"], ["TI_ARCH=vulkan"]])
def test_vulkan_without_a_device_is_refused_in_one_line_before_any_work(tmp_path, how):
    env, args = with_env(how)
    env["VK_ICD_FILENAMES"] = str(tmp_path / "no_driver.json")  # the loader then finds no device
    r = cli(["run", PAPER, *SHORT, "--out", str(tmp_path / "o"), *args], env=env)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "no Vulkan device found" in lines[0] and "--arch cpu" in lines[0], r.stderr
    named = "--arch vulkan" if "--arch" in how else "TI_ARCH=vulkan"  # what the user typed
    assert lines[0].startswith(f"error: {named}: "), lines[0]
    assert not (tmp_path / "o" / "series.csv").exists()


def test_cuda_without_its_driver_falls_back_with_our_one_warning(tmp_path):
    if _has_library("cuda"):
        pytest.skip("a CUDA driver is installed here")
    r = cli(["run", PAPER, *SHORT, "--out", str(tmp_path), "--arch", "cuda"])
    assert r.returncode == 0, r.stderr[-2000:]
    warns = [x for x in r.stderr.splitlines() if "warning" in x.lower() or "[W " in x]
    assert len(warns) == 1 and "no CUDA driver (libcuda) found; running on the CPU" in warns[0], r.stderr


@pytest.mark.parametrize("cmd", ["run", "paper", "sweep"])
@pytest.mark.parametrize("where", ["file", "inside a file"])
def test_out_that_cannot_be_a_folder_is_refused_before_any_work(tmp_path, cmd, where):
    f = tmp_path / "taken"
    f.write_text("not a folder")
    out = f if where == "file" else f / "sub"
    target = {"run": [PAPER, *SHORT], "paper": ["--no-render"],
              "sweep": ["configs/sweep_showcase.toml", "--set", "time.T=0.01", "--quiet"]}[cmd]
    r = cli([cmd, *target, "--out", str(out)], timeout=60)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: --out {out}: ") and "Traceback" not in r.stderr
    assert ("is a file" if where == "file" else "which is a file") in lines[0]
    assert f.read_text() == "not a folder"


def test_bench_out_that_is_a_folder_is_refused(tmp_path):
    r = cli(["bench", "--quick", "--out", str(tmp_path)], timeout=60)
    assert r.returncode == 2 and "is a folder; name a file" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "f").write_text("")
    r = cli(["bench", "--quick", "--out", str(tmp_path / "f" / "x.json")], timeout=60)
    assert r.returncode == 2 and f"lies inside {tmp_path / 'f'}, which is a file; name a file in a folder" in r.stderr


def test_fast_math_is_opt_in_and_recorded(tmp_path):
    import json

    for flag, want in (([], False), (["--fast-math"], True)):
        out = tmp_path / str(want)
        r = cli(["run", PAPER, "--set", "time.T=0.01", "--no-render", "--out", str(out), *flag])
        assert r.returncode == 0, r.stderr[-2000:]
        assert json.loads((out / "summary.json").read_text())["fast_math"] is want
        assert json.loads((out / "run_info.json").read_text())["fast_math"] is want
        assert ("fast-math" in next(x for x in r.stdout.splitlines() if x.startswith("arch "))) is want


def test_version_and_quiet_print_no_taichi_banner(tmp_path):
    # Taichi prints "[Taichi] version ..." when it is imported; the command
    # switches it off where its output must be its own
    r = cli(["--version"])
    assert r.returncode == 0 and r.stdout.strip() == "taichi-mas 0.1.0" and "[Taichi]" not in r.stdout + r.stderr
    r = cli(["run", PAPER, *SHORT, "--out", str(tmp_path / "o")])
    assert r.returncode == 0 and "[Taichi]" not in r.stdout + r.stderr, r.stdout + r.stderr
    assert (tmp_path / "o" / "summary.json").exists()


@pytest.mark.parametrize("content", [b'name = "caf\xe9"  # Latin-1\n', bytes(range(256))])
@pytest.mark.parametrize("cmd", [["check"], ["run", "--no-render", "--out", "OUT"], ["sweep", "--out", "OUT"]])
def test_a_config_that_is_not_utf8_text_is_refused_in_one_line(tmp_path, content, cmd):
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    args = [a.replace("OUT", str(tmp_path / "out")) for a in cmd]
    r = cli([args[0], str(path), *args[1:]])
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(err) == 1, r.stderr
    assert f"{path}: not UTF-8 text" in err[0] and "save it as UTF-8" in err[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("sets,words", [
    (["initial.type=\"file\"", "initial.path=\"nope.npy\""], "--set initial.path=\"nope.npy\": initial.path = 'nope.npy': cannot read"),
    (["initial.type=\"file\"", "initial.path=\"paper_icma05.toml\""], "is not a NumPy .npy array"),
    (["control.controller=\"taichi_mas.laws:PIRelease\"", "control.params.gian=2"],
     "--set control.params.gian=2: control.params: PIRelease(**params) raised TypeError"),
])
def test_check_refuses_what_a_run_refuses_while_it_sets_up(sets, words):
    # the initial field's file and the controller's params are met when a
    # run sets up, before its first step: check meets them too
    r = cli(["check", PAPER, *[a for s in sets for a in ("--set", s)]])
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and "Traceback" not in r.stderr, r.stderr
    assert words in err[0], err[0]


def test_bench_says_which_step_of_how_many_before_each(monkeypatch):
    from taichi_mas import bench

    rows = [{"row": "startup", "cold_s": 2.0, "warm_s": 1.0}, [{"row": "startup", "cold_s": 3.0, "warm_s": 1.5}] * 2]
    monkeypatch.setattr(bench, "plan", lambda quick, arch: [("start-up", lambda: rows[0]), ("two more", lambda: rows[1])])
    seen = []
    got = bench.run(True, None, log=lambda text: seen.append(("row", text)),
                    progress=lambda text: seen.append(("progress", text)))
    assert [r["row"] for r in got] == ["environment", "startup", "startup", "startup"]
    kinds = [k for k, _ in seen]
    assert kinds == ["row", "progress", "row", "progress", "row", "row", "progress"]  # the header, then each step
    assert seen[1][1].startswith("bench: step 1 of 2, start-up (") and seen[3][1].startswith("bench: step 2 of 2, two more")
    assert seen[-1][1].startswith("bench: 2 steps done in ")


def test_the_quick_bench_plan_is_the_matrix_it_measures():
    from taichi_mas import bench

    whats = [w for w, _ in bench.plan(True, None)]
    assert len(whats) == len(set(whats))  # every step says what it measures, once
    assert len(bench.plan(False, None)) > len(whats)


def test_a_user_run_row_takes_the_rate_from_two_run_lengths(monkeypatch):
    # benchmarks/user_run.py: the fixed costs (compile, set-up) cancel in the
    # difference of two run lengths; the rate is nodes x substeps per step time
    from types import SimpleNamespace

    from taichi_mas import runtime
    from taichi_mas.benchmarks import user_run

    monkeypatch.setattr(runtime, "ensure", lambda *a, **k: None)
    monkeypatch.setattr(user_run, "stepping_s", lambda cfg, sets, prec, steps, dt, arch: 3.0 + 0.004 * steps)
    monkeypatch.setattr(user_run, "copy_bound", lambda n, prec: 5e8)
    # (three rounds, all alike here: the median round is any of them)
    prof = {"stencil": 3.0, "row": 0.5, "reads": 0.3, "cells": 0.1, "control": 0.0, "robots": 0.1, "step": 4.0}
    monkeypatch.setattr(user_run, "phase_profile", lambda sc, n: (prof, SimpleNamespace(n_sensors=841, n_robots=4)))
    r = user_run.measure("field_1024")
    assert r["s_per_step"] == pytest.approx(0.004)
    assert r["node_updates_per_s"] == pytest.approx(1024 * 1024 / 0.004)
    assert r["over_copy"] == pytest.approx(1024 * 1024 / 0.004 / 5e8)
    assert r["row_and_reads_share"] == pytest.approx(0.2)
    text = user_run.line(r)
    assert "0.52x (median of 3 rounds: 0.52, 0.52, 0.52)" in text and "row + reads 20 %" in text
    assert "stencil 3.0, row 0.5, reads 0.3, cells 0.1, control 0.0, robots 0.1 of 4.0" in text


def test_no_help_text_promises_a_time():
    # what a command takes depends on the machine: its help says what it does instead
    import argparse
    import re

    from taichi_mas.parser import build_parser

    def texts(p):
        for a in p._actions:
            yield a.help or ""
            if isinstance(a, argparse._SubParsersAction):
                yield from (c.help or "" for c in a._choices_actions)
                for sub in a.choices.values():
                    yield from texts(sub)

    found = [t for t in texts(build_parser()) if re.search(r"\b(second|minute|hour)s?\b|\bunder a\b", t)]
    assert not found, found
