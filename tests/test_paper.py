"""The paper scenario end to end: the claims table and regression values.

Regression values are this implementation's own (`taichi-mas paper`, f64,
cpu, 2026-12-13 UTC); what they must match in the paper is checked by the claims
table. Tolerances: the safe fractions are counts of 841 sensors, exact unless
a reading sits within round-off of a threshold, so they get half a sensor
(0.5/841); the sums and distances get 1e-6 relative, far above the 1e-14
differences that FMA contraction or reduction order can cause across CPUs.
"""

import re

import pytest

from taichi_mas import config
from taichi_mas.paper import reproduce

PAPER = "configs/paper_icma05.toml"


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    sc = config.load("configs/paper_icma05.toml")
    return reproduce(sc, tmp_path_factory.mktemp("paper"), quiet=True, render=False)


def test_every_claim_of_sec_v_holds(paper):
    failed = [(r["figure"], r["claim"], r["ours"]) for r in paper["table"] if not r["holds"]]
    assert not failed


def test_report_files(paper, tmp_path_factory):
    out = paper["runs"]["cvt"].out.parent
    text = (out / "report.md").read_text()
    assert "| Fig. 8 |" in text and "K_c = 0.085835" in text
    for mode in ("cvt", "uniform", "uncontrolled", "cvt_no_obstacle"):
        assert (out / mode / "series.csv").exists() and (out / mode / "summary.json").exists()


SAFE = 0.5 / 841
REGRESSION = {
    "cvt": {"final_over_peak": 0.3400069460891051, "t_peak": 1.288,
            "min_obstacle_distance": [0.3180668827715772, 0.24830644519694528, 0.06885234937256235,
                                      0.05072620837875178],
            "safe_fraction_at": {"1": 0.8442330558858501, "2": 0.7966706302021402, "3": 0.8585017835909631,
                                 "4": 0.9429250891795481, "5": 0.9797859690844232},
            "t_safe_90": 3.418},
    "uniform": {"final_over_peak": 0.43311045546822907, "t_peak": 1.522,
                "safe_fraction_at": {"1": 0.8382877526753864, "2": 0.7705112960760998, "3": 0.7586206896551724,
                                     "4": 0.769322235434007, "5": 0.7728894173602853}},
    "uncontrolled": {"final_over_peak": 1.0, "t_peak": 5.0,
                     "safe_fraction_at": {"1": 0.8216409036860879, "2": 0.6979785969084422,
                                          "3": 0.638525564803805, "4": 0.605231866825208, "5": 0.5778834720570749}},
}


@pytest.mark.parametrize("mode", list(REGRESSION))
def test_regression_values(paper, mode):
    s = paper["runs"][mode].summary
    want = REGRESSION[mode]
    assert s["final_over_peak"] == pytest.approx(want["final_over_peak"], rel=1e-6)
    assert s["t_peak"] == pytest.approx(want["t_peak"], abs=1e-9)
    assert s["monotone_after_peak"]
    for k, v in want["safe_fraction_at"].items():
        assert s["safe_fraction_at"][k] == pytest.approx(v, abs=SAFE)
    if "min_obstacle_distance" in want:
        assert s["min_obstacle_distance"] == pytest.approx(want["min_obstacle_distance"], rel=1e-6)
        assert s["unavoidable_collision_steps"] == 0
        assert s["t_safe_90"] == pytest.approx(want["t_safe_90"], abs=1e-9)


def test_one_screen_summary_stays_one_screen_for_a_swarm_and_a_short_run():
    # 40 robots: only the three closest to the obstacle are named; T < 1 s:
    # no safe-fraction sample yet, so the final value is shown instead
    from taichi_mas.runner import MAX_LISTED_ROBOTS, one_screen, run_scenario

    sc = config.load(PAPER, ["robots.layout=random", "robots.count=40", "time.T=0.2", "robots.t_react=0"])
    res = run_scenario(sc, None, quiet=True, render=False)
    s = res.summary
    text = one_screen(s, res.run_info)
    assert len(text.splitlines()) <= 12
    line = next(t for t in text.splitlines() if t.startswith("min obstacle d"))
    d = s["min_obstacle_distance"]
    closest = sorted(range(40), key=lambda i: d[i])[:3]
    assert len(re.findall(r"\br\d+ ", line)) == 3 and all(f"r{i + 1} {d[i]:.4f}" in line for i in closest)
    assert f"of 40 robots; {sum(x < 0 for x in d)} went inside" in line
    safe = next(t for t in text.splitlines() if t.startswith("safe sensors"))
    assert f"{100 * s['final_safe_fraction']:.1f}% at the end" in safe
    assert MAX_LISTED_ROBOTS < 40
    res = run_scenario(config.load(PAPER, ["time.T=0.2"]), None, quiet=True, render=False)
    few = one_screen(res.summary, res.run_info)
    assert few.count("r4 ") == 1 and "closest" not in few


def test_committed_paper_renders_match_the_current_config():
    # renders/paper_icma05 is what `make demo` writes; a change of a default
    # (or of the config) must come with a rerun, and the files must point at
    # each other and at no one's home directory
    import json
    from pathlib import Path

    s = json.loads(Path("renders/paper_icma05/cvt/summary.json").read_text())
    assert Path(s["render"]["path"]).is_file()
    assert not Path(s["config"]["source_file"]).is_absolute()
    want = config.to_dict(config.load(PAPER))
    want["source_file"] = s["config"]["source_file"]
    assert s["config"] == want


def test_shown_paths_are_relative_inside_the_working_directory_only():
    import os

    from taichi_mas.runner import shown_path

    assert shown_path(os.path.abspath(PAPER)) == PAPER
    assert shown_path("/etc/hostname") == "/etc/hostname"
    assert shown_path("") == "" and shown_path("<dict>") == "<dict>"  # no file: left as it is


def test_make_demo_rewrites_the_committed_renders_byte_for_byte(tmp_path):
    # what `make demo` does, in a copy of the working directory: every file of
    # renders/paper_icma05 that git tracks must come out the same, so that a
    # rerun on any machine leaves `git status` clean (run_info.json, which
    # holds the machine's facts, is ignored)
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    shutil.copytree("configs", tmp_path / "configs")
    r = subprocess.run([sys.executable, "-m", "taichi_mas.cli", "paper", "--quiet", "--config", PAPER,
                        "--out", "renders/paper_icma05"],
                       cwd=tmp_path, capture_output=True, text=True, env={**__import__("os").environ,
                                                                           "MPLBACKEND": "Agg"})
    assert r.returncode == 0, r.stderr[-2000:]
    tracked = subprocess.run(["git", "ls-files", "renders/paper_icma05"], capture_output=True, text=True,
                             check=True).stdout.split()
    assert len(tracked) > 20
    # against the committed bytes, not the working tree (a local rerun must not hide a change)
    committed = {f: subprocess.run(["git", "show", f"HEAD:{f}"], capture_output=True, check=True).stdout
                 for f in tracked}
    differ = [f for f in tracked if (tmp_path / f).read_bytes() != committed[f]]
    assert not differ, f"make demo would rewrite {differ}"
    made = {str(p.relative_to(tmp_path)) for p in (tmp_path / "renders").rglob("*") if p.is_file()}
    assert made - set(tracked) == {f"renders/paper_icma05/{k}/run_info.json"
                                   for k in ("cvt", "uniform", "uncontrolled", "cvt_no_obstacle")}


def test_the_large_config_s_robots_dodge_its_obstacles():
    # configs/large_4096.toml's robots and obstacles on a 512^2 field (the
    # avoidance does not depend on the grid; the full size is measured in its
    # comments): no robot inside an obstacle, no unavoidable step
    from taichi_mas import metrics
    from taichi_mas.simulation import Simulation

    sc = config.load("configs/large_4096.toml", ["grid.nx=512", "grid.ny=512", "render.enabled=false"])
    s = metrics.summarize(Simulation(sc).run().series(0), sc)
    assert min(s["min_obstacle_distance"]) > 0 and s["unavoidable_collision_steps"] == 0
    assert s["t_safe_90"] == 0.0  # never below 90 % safe: nothing to recover from
