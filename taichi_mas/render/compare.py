"""Runs side by side: ``taichi-mas compare RUN_DIR ... --out DIR``.

Reads only the files each run wrote (series.csv, summary.json), so any runs
of one domain can be compared (a control law of one's own against the
paper's, docs/model.md §14): DIR/sensor_sum.png and DIR/safe.png draw
every run's curve, DIR/metrics.png every run in the layout of a run's own
metrics.png, and DIR/compare.md / compare.json hold the numbers of
:data:`COLUMNS`, each read from the run's summary.json.
"""

from __future__ import annotations

import json
from pathlib import Path

from .figures import SAFE_TITLE, SUM_TITLE, fig_metrics, fig_safe, fig_sensor_sum, load_run

COLOURS = ("#c0392b", "#1e8449", "#7d3c98", "#2471a3", "#ca6f1e", "#555555")
LINES = ("-", "--", "-.", ":")

NEEDED = ("name", "final_over_peak", "peak_sensor_sum", "final_safe_fraction", "final_overdose_fraction",
          "t_safe_90", "ledger", "config")

# (heading, how it is read from summary.json, format)
COLUMNS = (
    ("final / peak of the sensor sum", lambda s: s["final_over_peak"], "{:.1%}"),
    ("peak sensor sum", lambda s: s["peak_sensor_sum"], "{:.3f}"),
    ("safe share at the end", lambda s: s["final_safe_fraction"], "{:.1%}"),
    ("overdosed share at the end", lambda s: s["final_overdose_fraction"], "{:.1%}"),
    ("back to 90 % safe at [s] (t_safe_90)", lambda s: s["t_safe_90"], "{:.3f}"),
    ("neutraliser released", lambda s: s["ledger"]["released"], "{:.5f}"),
    ("pollutant released by the sources", lambda s: s["ledger"]["source_in"], "{:.5f}"),
)


def _cell(v, fmt: str) -> str:
    return "never" if v is None else fmt.format(v)  # t_safe_90 of a run that never recovered 90 %


def law_of(summary: dict) -> str:
    """The control law a run used, as its config names it."""
    control = summary["config"]["control"]
    return control.get("controller") or control["mode"]


def load_runs(dirs: list[Path]) -> dict:
    """name -> RunFiles of each run folder, in order; ValueError or
    FileNotFoundError naming a folder that is not a run of this version."""
    runs = {}
    for d in dirs:
        d = Path(d)
        if not (d / "series.csv").exists() or not (d / "summary.json").exists():
            raise FileNotFoundError(f"{d} is not a run folder (no series.csv and summary.json); "
                                    f"`taichi-mas run CONFIG --out {d}` writes one")
        run = load_run(d)
        missing = [k for k in NEEDED if k not in run.summary]
        if missing or "released" not in run.summary.get("ledger", {}) or "control" not in run.summary.get("config", {}):
            raise ValueError(f"{d}/summary.json lacks {', '.join(missing) or 'the ledger or config'}: it was written "
                             f"by an older taichi-mas; run it again (taichi-mas run CONFIG --out {d})")
        key = run.summary["name"]
        if key in runs:  # e.g. the paper's cvt and uniform runs: the folder tells them apart
            key = f"{key}/{d.name}"
        k = 2
        while key in runs:
            key, k = f"{run.summary['name']}/{d.name} #{k}", k + 1
        runs[key] = run
    domains = {(r.sc.grid.Lx, r.sc.grid.Ly) for r in runs.values()}
    if len(domains) > 1:
        raise ValueError(f"the runs have different domains {sorted(domains)}: a sensor sum compares only on one")
    return runs


def compare(runs: dict, out: Path) -> list[Path]:
    """Figures and tables of runs (load_runs) into out; the files written."""
    styles = {k: (f"{k} ({law_of(r.summary)})", COLOURS[i % len(COLOURS)], LINES[i // len(COLOURS) % len(LINES)])
              for i, (k, r) in enumerate(runs.items())}
    out = Path(out)
    paths = [fig_sensor_sum(runs, out / "sensor_sum.png", styles, title=SUM_TITLE),
             fig_safe(runs, out / "safe.png", styles, title=SAFE_TITLE),
             fig_metrics(runs, out / "metrics.png", styles, title="The runs over time")]
    rows = {k: {"dir": str(r.dir), "law": law_of(r.summary),
                **{h: f(r.summary) for h, f, _ in COLUMNS}} for k, r in runs.items()}
    (out / "compare.json").write_text(json.dumps(rows, indent=2) + "\n")
    lines = ["| run | law | " + " | ".join(h for h, _, _ in COLUMNS) + " |",
             "|" + " --- |" * (len(COLUMNS) + 2)]
    for k, row in rows.items():
        lines.append(f"| {k} | `{row['law']}` | " + " | ".join(_cell(row[h], fmt) for h, _, fmt in COLUMNS) + " |")
    (out / "compare.md").write_text("\n".join(lines) + "\n")
    return [*paths, out / "compare.json", out / "compare.md"]
