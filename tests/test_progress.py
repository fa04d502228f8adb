"""The progress bar tells the truth: what is left, and no "0 s left" while frames are still drawn."""

import io
import re

from taichi_mas import config
from taichi_mas.render.animation import FrameRecorder
from taichi_mas.simulation import Simulation
from taichi_mas.trackers import Progress

PAPER = "configs/paper_icma05.toml"


class FakeSim:
    def __init__(self, n_total):
        self.n, self.n_total, self.t = 0, n_total, 0.0


def test_time_left_leaves_out_the_compile_of_the_first_chunk():
    # 10 s of compile before the first stop, then 0.01 s per 1 % of the run:
    # half way through, 0.5 s are left (a rate since the start said ~10 s)
    now = [0.0]
    out = io.StringIO()
    bar = Progress(1000, enabled=True, stream=out, label="run", clock=lambda: now[0])
    sim = FakeSim(1000)
    bar.initialize(sim)
    now[0] = 10.0
    for n in range(10, 501, 10):
        sim.n = n
        bar.handle(sim)
        now[0] += 0.2  # past the 0.1 s redraw throttle: every stop is drawn
    lines = out.getvalue().split("\r")
    assert "estimating" in lines[1]
    left = float(re.search(r"([\d.]+) s left", lines[-1]).group(1))
    assert abs(left - 0.2 * 50) < 1e-6  # 50 more stops at 0.2 s each
    assert "50.0%" in lines[-1]


def run_with_a_bar(tmp_path):
    """A short paper run with the animation and an enabled bar: (what the bar wrote, the recorder)."""
    sc = config.load(PAPER, ["time.T=0.2", "render.stride=25", "render.width=256", "render.height=128"])
    out = io.StringIO()
    sim = Simulation(sc)
    bar = Progress(sim.n_total, enabled=True, stream=out, label="paper")
    rec = FrameRecorder(sc, tmp_path, quiet=True, progress=bar)
    sim.run([bar, rec])
    return out.getvalue(), rec


def test_drawing_the_frames_after_the_last_step_is_a_phase_of_its_own(tmp_path):
    text, rec = run_with_a_bar(tmp_path)
    sim_line, render_line = text.split("\n")[:2]
    assert sim_line.split("\r")[-1].startswith("paper simulate [") and "100.0%" in sim_line
    last = render_line.split("\r")[-1]
    assert last.startswith("paper render [") and "100.0%" in last and f"{rec.n_frames}/{rec.n_frames} frames" in last
    assert text.endswith("\n") and text.count("\n") == 2


def test_frames_drawn_during_the_run_leave_the_bar_to_the_run(tmp_path, monkeypatch):
    # with the colour range fixed at the first frame (the views outgrew the
    # buffer), frames are drawn as the run goes: no render phase interrupts
    # the simulate bar, which ends at 100 %
    from taichi_mas.render import animation

    monkeypatch.setattr(animation, "BUFFER_BYTES", 0)
    text, rec = run_with_a_bar(tmp_path)
    assert "render" not in text and rec.fixed_early and rec.n_frames == 5
    assert text.split("\r")[-1].startswith("paper simulate [") and "100.0%" in text.split("\r")[-1]
