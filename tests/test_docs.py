"""The documentation does what it says: the README's Python example runs,
docs/usage.md's generated tables are those of the code, and the links lead
somewhere."""

import argparse
import re
import subprocess
import sys
import typing
from dataclasses import fields, is_dataclass
from pathlib import Path

import pytest

from taichi_mas import config, usage_doc
from taichi_mas.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = [README, ROOT / "docs" / "usage.md", ROOT / "docs" / "performance.md", ROOT / "docs" / "architecture.md"]


def python_blocks(path: Path) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", path.read_text(), re.S | re.M)


def test_readme_python_example_runs(monkeypatch, capsys):
    blocks = python_blocks(README)
    assert len(blocks) == 1, f"README.md has {len(blocks)} python blocks; this test runs the one API example"
    monkeypatch.chdir(ROOT)  # its paths are the repository's
    exec(compile(blocks[0], "README.md (python block)", "exec"), {"__name__": "readme_example"})
    out = capsys.readouterr().out
    assert "t = 1.00 s" in out and "sum of readings: peak" in out and "max_residual" in out, out


def test_usage_md_is_current():
    path = usage_doc.USAGE_MD
    text = path.read_text()
    assert usage_doc.render(text) == text, (f"{path.relative_to(ROOT)} is stale (the CLI's flags or the schema "
                                           f"changed): run `{usage_doc.COMMAND}`, which rewrites it")


def test_every_flag_and_key_says_what_it_is():
    ap = build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    no_help = [f"{name} {a.option_strings[0] if a.option_strings else a.dest}"
               for name, p in sub.choices.items() for a in p._actions
               if not isinstance(a, argparse._HelpAction) and not a.help]
    assert not no_help, f"flags without help= in taichi_mas/cli.py (docs/usage.md shows it): {no_help}"
    no_help = [name for name, h in ((a.dest, a.help) for a in sub._choices_actions) if not h]
    assert not no_help, f"commands without help= in taichi_mas/cli.py: {no_help}"

    def walk(cls, prefix=""):
        hints = typing.get_type_hints(cls)
        for f in fields(cls):
            yield f"{prefix}{f.name}", f
            typ, inner = hints[f.name], config._tuple_of_dataclass(hints[f.name])
            if is_dataclass(typ):
                yield from walk(typ, f"{prefix}{f.name}.")
            elif inner is not None:
                yield from walk(inner, f"{prefix}{f.name}.N.")

    bare = [k for k, f in walk(config.Scenario) if not f.metadata.get("doc") or "unit" not in f.metadata]
    assert not bare, f"schema keys without _key(default, unit, doc) in taichi_mas/config.py: {bare}"


def test_every_key_is_in_usage_md():
    text = usage_doc.USAGE_MD.read_text()
    for heading, _, rows in usage_doc.key_sections():
        for key, *_ in rows:
            assert f"| `{key}` |" in text, key
    for side in ("x0", "x1", "y0", "y1"):  # the four sides share one table; it names them
        assert f"{side} (side" in text


def test_the_generator_does_not_load_taichi():
    code = ("import sys; from taichi_mas import usage_doc; usage_doc.render(usage_doc.USAGE_MD.read_text()); "
            "print('taichi' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def test_the_generator_refuses_a_missing_or_unknown_block():
    text = usage_doc.USAGE_MD.read_text()
    cut = re.sub(r"<!-- BEGIN GENERATED: flags plot -->.*?<!-- END GENERATED: flags plot -->\n", "", text, flags=re.S)
    with pytest.raises(ValueError, match="lacks the generated block.*'flags plot'.*python -m taichi_mas.usage_doc"):
        usage_doc.render(cut)
    with pytest.raises(ValueError, match="'flags nothing'"):
        usage_doc.render(text + "<!-- BEGIN GENERATED: flags nothing -->\n<!-- END GENERATED: flags nothing -->\n")


def test_check_mode_reports_a_stale_file(tmp_path, capsys):
    stale = tmp_path / "usage.md"
    stale.write_text(usage_doc.USAGE_MD.read_text().replace("| `grid.nx` |", "| `grid.nx_old` |"))
    assert usage_doc.main(["--check", "--path", str(stale)]) == 1
    assert "python -m taichi_mas.usage_doc" in capsys.readouterr().err
    assert usage_doc.main(["--path", str(stale)]) == 0  # rewrites it
    assert stale.read_text() == usage_doc.USAGE_MD.read_text()


def test_readme_is_the_front_door():
    lines = README.read_text().splitlines()
    assert len(lines) <= 150, f"README.md has {len(lines)} lines (at most 150: details go to docs/)"
    head = "\n".join(lines[:10])
    assert "make demo" in head and "make test" in head
    text = README.read_text()
    assert not re.search(r"shared/|the spec\b|\bspec \d", text, re.I), "the repository stands on its own"


def slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    h = re.sub(r"[`*_]", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", h).replace(" ", "-")


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_links_lead_somewhere(doc):
    text = re.sub(r"^```.*?^```", "", doc.read_text(), flags=re.S | re.M)
    bad = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+://", target):
            continue
        path, _, anchor = target.partition("#")
        file = (doc.parent / path).resolve() if path else doc
        if not file.exists():
            bad.append(target)
        elif anchor and file.suffix == ".md":
            heads = re.findall(r"^#+ (.*)$", re.sub(r"^```.*?^```", "", file.read_text(), flags=re.S | re.M), re.M)
            if anchor not in {slug(h) for h in heads}:
                bad.append(target)
    assert not bad, f"{doc.name}: links to nothing: {bad}"
