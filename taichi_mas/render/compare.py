"""Runs side by side: ``taichi-mas compare RUN_DIR ... --out DIR``.

Reads only the files each run wrote (series.csv, summary.json), so any runs
of one domain can be compared (a control law of one's own against the
paper's, docs/model.md §14): DIR/sensor_sum.png and DIR/safe.png draw
every run's curve, and DIR/compare.md / compare.json hold the numbers of
:data:`COLUMNS`, each read from the run's summary.json.
"""

from __future__ import annotations

import json
from pathlib import Path

from .figures import fig_safe, fig_sensor_sum, load_run

COLOURS = ("#c0392b", "#1e8449", "#7d3c98", "#2471a3", "#ca6f1e", "#555555")
LINES = ("-", "--", "-.", ":")

# (heading, how it is read from summary.json, format)
COLUMNS = (
    ("final / peak of the sensor sum", lambda s: s["final_over_peak"], "{:.1%}"),
    ("peak sensor sum", lambda s: s["peak_sensor_sum"], "{:.3f}"),
    ("safe share at the end", lambda s: s["final_safe_fraction"], "{:.1%}"),
    ("overdosed share at the end", lambda s: s["final_overdose_fraction"], "{:.1%}"),
    ("first t with 90 % safe [s]", lambda s: s["t_safe_90"], "{:.3f}"),
    ("neutraliser released", lambda s: s["ledger"]["released"], "{:.5f}"),
    ("pollutant released by the sources", lambda s: s["ledger"]["source_in"], "{:.5f}"),
)


def _cell(v, fmt: str) -> str:
    return "never" if v is None else fmt.format(v)  # t_safe_90 of a run that never reached 90 %


def law_of(summary: dict) -> str:
    """The control law a run used, as its config names it."""
    control = summary["config"]["control"]
    return control.get("controller") or control["mode"]


def compare(dirs: list[Path], out: Path) -> list[Path]:
    """Figures and tables of the runs in dirs (in that order) into out; the files written."""
    runs = {}
    for d in dirs:
        d = Path(d)
        if not (d / "series.csv").exists() or not (d / "summary.json").exists():
            raise FileNotFoundError(f"{d} is not a run folder (no series.csv and summary.json); "
                                    f"`taichi-mas run CONFIG --out {d}` writes one")
        run = load_run(d)
        key = run.summary["name"]
        if key in runs:  # e.g. the paper's cvt and uniform runs: the folder tells them apart
            key = f"{key}/{d.name}"
        runs[key] = run
    domains = {(r.sc.grid.Lx, r.sc.grid.Ly) for r in runs.values()}
    if len(domains) > 1:
        raise ValueError(f"the runs have different domains {sorted(domains)}: a sensor sum compares only on one")
    styles = {k: (f"{k} ({law_of(r.summary)})", COLOURS[i % len(COLOURS)], LINES[i // len(COLOURS) % len(LINES)])
              for i, (k, r) in enumerate(runs.items())}
    out = Path(out)
    paths = [fig_sensor_sum(runs, out / "sensor_sum.png", styles, title="Sum of the sensor readings"),
             fig_safe(runs, out / "safe.png", styles, title="Sensors in the safe band")]
    rows = {k: {"dir": str(r.dir), "law": law_of(r.summary),
                **{h: f(r.summary) for h, f, _ in COLUMNS}} for k, r in runs.items()}
    (out / "compare.json").write_text(json.dumps(rows, indent=2) + "\n")
    lines = ["| run | law | " + " | ".join(h for h, _, _ in COLUMNS) + " |",
             "|" + " --- |" * (len(COLUMNS) + 2)]
    for k, row in rows.items():
        lines.append(f"| {k} | `{row['law']}` | " + " | ".join(_cell(row[h], fmt) for h, _, fmt in COLUMNS) + " |")
    (out / "compare.md").write_text("\n".join(lines) + "\n")
    return [*paths, out / "compare.json", out / "compare.md"]
