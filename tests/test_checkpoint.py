"""Checkpoint and resume (taichi_mas/checkpoint.py): a run interrupted by
SIGINT after its first checkpoint, then resumed, ends with the same
series.csv, summary.json and GIF as a run that was never interrupted, bit
for bit; a damaged, foreign or mismatched checkpoint is refused in one
line and nothing is loaded."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from taichi_mas import checkpoint as ckpt, config
from taichi_mas.simulation import Simulation

PAPER = "configs/paper_icma05.toml"
# long enough to interrupt (about 3 s of steps here, the parallel driver), short enough for the suite;
# frames every 100 steps, so the GIF has frames from before and after the stop
SLOW = ["--set", "grid.nx=201", "--set", "grid.ny=201", "--set", "time.T=2.4", "--set", "render.stride=100",
        "--set", "render.width=320", "--set", "render.height=160", "--set", "render.snapshots=[0.3, 1.0]",
        "--set", "run.checkpoint_every=0.5"]


def cli(args, **kw):
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-m", "taichi_mas.cli", *args], capture_output=True, text=True, env=env,
                          **kw)


def outputs(d: Path) -> dict:
    # the same bytes but for the output folder's name (the animation's path)
    summary = (d / "summary.json").read_bytes().replace(str(d).encode(), b"OUT")
    return {"series": (d / "series.csv").read_bytes(), "summary": summary,
            "gif": (d / "paper_icma05.gif").read_bytes(), "metrics": (d / "metrics.png").read_bytes(),
            "snapshots": (d / "snapshots.npz").exists()}


# both views of the animation: each keeps its own state across the checkpoint (the field
# view: its aggregated frames, colour tables and the largest release rate so far)
VIEWS = {"paper": [], "field": ["--set", "render.view=field", "--set", "render.width=400", "--set", "render.height=300"]}


@pytest.fixture(scope="module", params=sorted(VIEWS))
def uninterrupted(request, tmp_path_factory):
    d = tmp_path_factory.mktemp("whole") / "o"
    r = cli(["run", PAPER, *SLOW, *VIEWS[request.param], "--quiet", "--out", str(d)])
    assert r.returncode == 0, r.stderr
    assert not (d / "checkpoint.pkl").exists()  # gone once the run has finished
    return request.param, outputs(d)


def test_an_interrupted_run_resumes_bit_for_bit(tmp_path, uninterrupted):
    view, uninterrupted = uninterrupted
    d = tmp_path / "o"
    env = {**os.environ, "MPLBACKEND": "Agg"}
    p = subprocess.Popen([sys.executable, "-m", "taichi_mas.cli", "run", PAPER, *SLOW, *VIEWS[view], "--quiet",
                          "--out", str(d)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    ck = d / "checkpoint.pkl"
    t0 = time.monotonic()
    while not ck.exists() and p.poll() is None and time.monotonic() - t0 < 120:
        time.sleep(0.05)
    assert ck.exists(), "no checkpoint came before the run ended"
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, (p.returncode, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"taichi-mas run --resume {d}" in lines[0], err
    assert not (d / "series.csv").exists()  # nothing written as if it had finished
    r = cli(["run", "--resume", str(d), "--quiet"])
    assert r.returncode == 0, r.stderr
    got = outputs(d)
    assert got["series"] == uninterrupted["series"]
    assert got["summary"] == uninterrupted["summary"]
    assert got["gif"] == uninterrupted["gif"]
    assert got["metrics"] == uninterrupted["metrics"]
    assert not ck.exists()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A checkpoint of a short run, made by interrupting it at once."""
    d = tmp_path_factory.mktemp("ck") / "o"
    env = {**os.environ, "MPLBACKEND": "Agg"}
    p = subprocess.Popen([sys.executable, "-m", "taichi_mas.cli", "run", PAPER, *SLOW, "--quiet", "--out", str(d)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    t0 = time.monotonic()  # the first periodic checkpoint: the handlers are in place by then
    while not (d / "checkpoint.pkl").exists() and p.poll() is None and time.monotonic() - t0 < 120:
        time.sleep(0.05)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 143, err
    return d / "checkpoint.pkl"


def _refused(r, *words):
    lines = r.stderr.strip().splitlines()
    assert r.returncode != 0 and len(lines) == 1, r.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_a_truncated_checkpoint_is_refused(tmp_path, checkpoint):
    d = tmp_path / "o"
    d.mkdir()
    b = checkpoint.read_bytes()
    (d / "checkpoint.pkl").write_bytes(b[:len(b) // 2])
    _refused(cli(["run", "--resume", str(d)]), "truncated or damaged", "nothing was loaded")
    (d / "checkpoint.pkl").write_bytes(b"not a checkpoint\n" + b[:100])
    _refused(cli(["run", "--resume", str(d)]), "not a taichi-mas checkpoint")


def test_a_checkpoint_of_another_config_is_refused(checkpoint):
    r = cli(["run", PAPER, "--resume", str(checkpoint.parent)])  # the paper as it is, not SLOW's
    _refused(r, "another config", "--resume")


def test_a_checkpoint_of_another_layout_is_refused(tmp_path, checkpoint):
    d = tmp_path / "o"
    d.mkdir()
    head, _, body = checkpoint.read_bytes().partition(b"\n")
    h = json.loads(head)
    h["format"] = 0
    (d / "checkpoint.pkl").write_bytes(json.dumps(h).encode() + b"\n" + body)
    _refused(cli(["run", "--resume", str(d)]), "format 0")


def test_resume_with_flags_of_another_run_is_refused(checkpoint):
    _refused(cli(["run", "--resume", str(checkpoint.parent), "--precision", "f32"]), "--precision f32",
             "does not apply to --resume")
    _refused(cli(["run", "--resume", str(checkpoint.parent), "--no-render"]), "--no-render")


def test_resume_without_a_checkpoint_is_refused(tmp_path):
    _refused(cli(["run", "--resume", str(tmp_path)]), "cannot read the checkpoint")


def test_a_rerun_into_an_unfinished_runs_folder_is_refused_unless_asked(tmp_path):
    # a run would start from step 0 and delete the checkpoint it finds: it
    # is refused in one line naming --resume and the flag that discards it
    out = tmp_path / "run"
    out.mkdir()
    sim = Simulation(config.load(PAPER, ["time.T=0.02"]))
    sim.advance(4)
    ckpt.save(ckpt.path_in(out), sim, [], {"config_sha256": "x"})
    cmd = [sys.executable, "-m", "taichi_mas.cli", "run", PAPER, "--set", "time.T=0.02", "--no-render", "--quiet",
           "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"--out {out} holds an unfinished run's checkpoint (step 4 of 10)" in err[0]
    assert f"taichi-mas run --resume {out}" in err[0] and "--discard-checkpoint" in err[0]
    assert ckpt.path_in(out).exists()
    r = subprocess.run(cmd + ["--discard-checkpoint"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert not ckpt.path_in(out).exists() and (out / "summary.json").exists()


SWALLOWED = """
import os, signal, sys, time
from taichi_mas import interrupt
interrupt.catch()
try:  # a Ctrl-C that lands in code with a bare except, as Taichi's kernel decorator has
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(1)
except BaseException:
    pass
from taichi_mas.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_a_swallowed_interrupt_at_start_up_still_stops_the_run(tmp_path):
    d = tmp_path / "o"
    r = subprocess.run([sys.executable, "-c", SWALLOWED, "run", PAPER, "--quiet", "--no-render", "--out", str(d)],
                       capture_output=True, text=True, env={**os.environ, "MPLBACKEND": "Agg"})
    assert r.returncode == 130, r.stderr
    assert r.stderr == "interrupted (SIGINT) while starting; nothing was saved\n"
    assert not (d / "series.csv").exists()


@pytest.mark.parametrize("delay", [0.5, 1.0, 2.0])
def test_ctrl_c_at_start_up_stops_the_command_and_says_what_was_saved(tmp_path, delay):
    # the command, interrupted while it imports, compiles or steps
    # (which of them depends on the machine): never a finished run
    d = tmp_path / "o"
    p = subprocess.Popen([sys.executable, "-m", "taichi_mas", "run", PAPER, "--set", "grid.nx=301",
                          "--set", "grid.ny=301", "--quiet", "--out", str(d)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env={**os.environ, "MPLBACKEND": "Agg"})
    try:
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
    finally:
        p.kill()
    assert p.returncode == 130, err
    line = err.splitlines()[-1]
    assert err.endswith("\n") and line.startswith("interrupted (SIGINT)"), err
    if (d / "checkpoint.pkl").exists():
        assert f"saved {d / 'checkpoint.pkl'}; resume with: taichi-mas run --resume {d}" in line
    else:
        assert line.endswith("nothing was saved"), err
    assert not (d / "series.csv").exists()


def test_a_bare_interrupt_while_starting_says_nothing_was_saved():
    """Python's own KeyboardInterrupt, raised in a slow import or in ti.init before the
    run's handling starts, gets the message the command prints (it was printed bare)."""
    from taichi_mas import interrupt

    with pytest.raises(KeyboardInterrupt, match=r"^interrupted \(SIGINT\) while starting; nothing was saved$"):
        with interrupt.labelled("while starting; nothing was saved"):
            raise KeyboardInterrupt()
    with pytest.raises(KeyboardInterrupt, match=r"^interrupted \(SIGINT\) at step 5; x$"):  # its own message stays
        with interrupt.labelled("while starting; nothing was saved"):
            raise KeyboardInterrupt("interrupted (SIGINT) at step 5; x")
