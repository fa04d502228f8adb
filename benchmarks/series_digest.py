"""A digest of every shipped config's run per driver, to check a refactor
changed no number: the SHA-1 of each run's whole series and final field.

    python benchmarks/series_digest.py OUT.json [--precision f64|f32]
    python benchmarks/series_digest.py --compare OLD.json NEW.json

Each config in configs/ (configs/large_4096.toml shortened to time.T =
0.004 s) and each variant of the paper command (taichi_mas.paper.variants)
runs on the fused, parallel and GPU drivers (the GPU driver on this CPU);
a driver that refuses a config is recorded as refused. Run it on two
revisions on the same machine (the digests are bitwise, and the last bits
may differ between CPU models) and compare.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

from taichi_mas import config, paper, runtime
from taichi_mas.errors import ConfigError
from taichi_mas.simulation import Simulation

SHORT = {"large_4096.toml": ["time.T=0.004"]}
DRIVERS = ("fused", "parallel", "gpu")


def digests(precision: str) -> dict[str, str]:
    runtime.init("cpu", precision)
    root = Path(__file__).resolve().parent.parent / "configs"
    cases = [(p.name, config.load(p, SHORT.get(p.name, []))) for p in sorted(root.glob("*.toml"))]
    cases += [(f"paper:{k}", v) for k, v in paper.variants(config.load(root / "paper_icma05.toml")).items()]
    out = {}
    for name, sc in cases:
        for driver in DRIVERS:
            try:
                sim = Simulation(sc, driver)
            except ConfigError as e:
                out[f"{name}/{driver}"] = f"refused: {str(e)[:80]}"
                continue
            sim.run()
            out[f"{name}/{driver}"] = " ".join(hashlib.sha1(a.tobytes()).hexdigest()[:16]
                                               for a in (sim.series(0), sim.field(0)))
            print(f"{name}/{driver}: {out[f'{name}/{driver}']}", flush=True)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?")
    ap.add_argument("--precision", default="f64", choices=["f64", "f32"])
    ap.add_argument("--compare", nargs=2, metavar=("OLD", "NEW"))
    args = ap.parse_args(argv)
    if args.compare:
        old, new = (json.loads(Path(p).read_text()) for p in args.compare)
        runs = [k for k in old if not old[k].startswith("refused")]
        differ = [k for k in runs if old[k] != new.get(k)]
        print(f"{len(runs)} runs compared, {len(differ)} differ" + (": " + ", ".join(differ) if differ else ""))
        return 1 if differ else 0
    if not args.out:
        ap.error("give OUT.json, or --compare OLD NEW")
    Path(args.out).write_text(json.dumps(digests(args.precision), indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
