"""The package's structure: what the redesign promised, checked on the code.

- importing taichi_mas.config loads no Taichi (config runs no user code and
  compiles nothing when it validates);
- no import cycle, function-level imports included, and function-level
  imports only of optional or heavy third-party packages;
- only the registry (taichi_mas/drivers/__init__.py) names a concrete driver;
- a Simulation compiles every kernel of a step when it is built: advancing
  it compiles nothing new (so the compile time it reports is the real one).
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest
from taichi.lang import kernel_impl

from taichi_mas import config, drivers
from taichi_mas.simulation import Simulation

PKG = Path(__file__).resolve().parent.parent / "taichi_mas"
PAPER = "configs/paper_icma05.toml"
# third-party packages a function may import: optional extras, or Taichi
# where importing it (its banner, ~1 s) would slow a command that needs none
DEFERRED = {"taichi", "PIL", "matplotlib", "imageio", "imageio_ffmpeg", "ray", "scipy", "cma", "gymnasium",
            "pettingzoo"}


def modules() -> dict[str, Path]:
    out = {}
    for f in PKG.rglob("*.py"):
        parts = list(f.relative_to(PKG.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


def imports(name: str, f: Path, mods) -> list[tuple[str, bool]]:
    """(imported module of the package, at function level) for each import of f."""
    tree = ast.parse(f.read_text())
    top = {id(n) for n in tree.body}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = name.split(".") if f.name == "__init__.py" else name.split(".")[:-1]
            base = base[:len(base) - (node.level - 1)]
            mod = ".".join(base + ([node.module] if node.module else []))
            for a in node.names:
                target = f"{mod}.{a.name}" if f"{mod}.{a.name}" in mods else mod
                out.append((target, id(node) not in top))
    return out


def test_config_imports_no_taichi():
    r = subprocess.run([sys.executable, "-c", "import taichi_mas.config, sys; assert 'taichi' not in sys.modules"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_no_import_cycle():
    mods = modules()
    graph = {m: {t for t, _ in imports(m, f, mods) if t in mods and t != m} for m, f in mods.items()}
    state = {}

    def visit(m, path):
        state[m] = "open"
        for t in sorted(graph[m]):
            if state.get(t) == "open":
                pytest.fail("import cycle: " + " -> ".join(path[path.index(t):] + [t]))
            if t not in state:
                visit(t, path + [t])
        state[m] = "done"

    for m in sorted(mods):
        if m not in state:
            visit(m, [m])


# the command's entry imports the CLI, and with it Taichi, inside main(): only
# after it has caught SIGINT and SIGTERM (taichi_mas/interrupt.py says why)
SIGNALS_FIRST = {"taichi_mas.entry"}


def test_function_level_imports_are_only_of_deferred_packages():
    bad = []
    for m, f in modules().items():
        if m in SIGNALS_FIRST:
            continue
        tree = ast.parse(f.read_text())
        top = {id(n) for n in tree.body}
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in top:
                root = (node.module or "") if isinstance(node, ast.ImportFrom) else node.names[0].name
                if getattr(node, "level", 0) or root.split(".")[0] not in DEFERRED:
                    bad.append(f"{f.relative_to(PKG.parent)}:{node.lineno}")
    assert not bad, f"function-level imports of the package or of required packages: {bad}"


def test_only_the_registry_names_a_concrete_driver():
    mods = modules()
    concrete = {f"taichi_mas.drivers.{d}" for d in ("fused", "parallel", "gpu")}
    leaks = [(m, t) for m, f in mods.items() if not m.startswith("taichi_mas.drivers")
             for t, _ in imports(m, f, mods) if t in concrete]
    assert not leaks
    assert set(drivers.DRIVERS) == {"fused", "parallel", "gpu"}


@pytest.mark.parametrize("engine,model,law", [(e, m, "") for e in sorted(drivers.DRIVERS) for m in ("exact", "gabriel")]
                         + [("parallel", "exact", "taichi_mas.laws:PIRelease"), ("gpu", "gabriel", "taichi_mas.laws:CVT")])
def test_advancing_compiles_nothing_new(engine, model, law, monkeypatch):
    # a cell update is due at step 2 (t_react = 0.004 s, dt = 0.002 s): the
    # advance runs the update, the release and the robots' step too; with a
    # law of the user's, its observation's read-backs and its writes
    sets = [f"voronoi.model={model}", "robots.t_react=0.004", "time.T=0.02"]
    sets += [f"control.controller={law}"] + (["control.params.K_i=0.005"] if "PI" in law else []) if law else []
    sc = config.load(PAPER, sets)
    sim = Simulation(sc, engine)
    compiled = []
    real = kernel_impl.Kernel.materialize

    def counting(self, key=None, args=None, arg_features=None):
        if key not in self.compiled_kernels:
            compiled.append(self.func.__name__)
        return real(self, key, args, arg_features)

    monkeypatch.setattr(kernel_impl.Kernel, "materialize", counting)
    sim.advance(sim.n_total, observe_last=True)
    assert compiled == [], f"the {engine} driver compiled {compiled} after its warm-up"
