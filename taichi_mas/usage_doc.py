"""The generated parts of docs/usage.md: every command's flags and every config key.

    python -m taichi_mas.usage_doc           # rewrite docs/usage.md's generated blocks
    python -m taichi_mas.usage_doc --check   # exit 1 if they are stale

The flags come from the command's own parser (:func:`taichi_mas.cli.build_parser`),
the keys from the schema's dataclasses (:mod:`taichi_mas.config`), each key with the
unit and meaning declared beside it (``_key(default, unit, doc)``). Each block sits
between ``<!-- BEGIN GENERATED: name -->`` and ``<!-- END GENERATED: name -->``; the
prose around the blocks is written by hand and left as it is. Pure Python: neither
this module nor what it imports loads Taichi.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import typing
from dataclasses import MISSING, fields, is_dataclass
from pathlib import Path

from . import config as cfg
from .parser import build_parser

USAGE_MD = Path(__file__).resolve().parent.parent / "docs" / "usage.md"
COMMAND = "python -m taichi_mas.usage_doc"
BLOCK = re.compile(r"(<!-- BEGIN GENERATED: (?P<name>[^>]+?) -->\n)(?P<body>.*?)(<!-- END GENERATED: (?P=name) -->)",
                   re.S)


# --- config keys ----------------------------------------------------------------------------

def _cell(s: str) -> str:
    return s.replace("|", "\\|")


def _toml(v) -> str:
    """A default as it would be written in the TOML file."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{}" if not v else "{" + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + "}"
    return repr(v)


def _type(t) -> str:
    if t is int:
        return "integer"
    if t is float:
        return "number"
    if t is str:
        return "string"
    if t is bool:
        return "true/false"
    if t is dict:
        return "table"
    if typing.get_origin(t) is tuple:
        args = typing.get_args(t)
        if args == (float, float):
            return "[number, number]"
        if len(args) == 2 and args[1] is Ellipsis:
            inner = args[0]
            if inner is float:
                return "list of numbers"
            if typing.get_origin(inner) is tuple and typing.get_args(inner) == (float, float):
                return "list of [x, y]"
    raise TypeError(f"no name for the schema type {t}")


def _default(f):
    return f.default_factory() if f.default is MISSING else f.default


def _keys(cls) -> list:
    """The TOML keys of a table (Scenario.source_file is not one)."""
    return [f for f in fields(cls) if f.metadata.get("toml", True)]


def key_sections(cls=cfg.Scenario, prefix: str = "", title: str = "", doc: str = "", array: bool = False):
    """(heading, the table's meaning, rows) of every TOML table, depth first;
    rows: (dotted key, type, default, unit, meaning)."""
    hints = typing.get_type_hints(cls)
    rows, below = [], []
    subs = [f for f in _keys(cls) if is_dataclass(hints[f.name])]
    same = len(subs) == len(_keys(cls)) > 1 and len({hints[f.name] for f in subs}) == 1
    if same:  # boundary: four sides of one kind, documented once
        names = ", ".join(f"{f.name} ({f.metadata['doc']})" for f in subs)
        sub = hints[subs[0].name]
        yield from key_sections(sub, f"{prefix}<side>.", f"{title}.<side>" if title else "<side>",
                                f"one table per side: {names}")
        return
    for f in _keys(cls):
        t = hints[f.name]
        meta = f.metadata
        if "doc" not in meta:
            raise ValueError(f"{cls.__name__}.{f.name} has no meaning: declare it with _key(default, unit, doc) "
                             "in taichi_mas/config.py")
        key = f"{prefix}{f.name}"
        inner = cfg._tuple_of_dataclass(t)
        if is_dataclass(t):
            below.append((t, f"{key}.", key, meta["doc"], False))
        elif inner is not None:
            below.append((inner, f"{key}.<N>.", key, meta["doc"], True))
        else:
            rows.append((key, _type(t), _toml(_default(f)), meta["unit"], meta["doc"]))
    if rows:
        yield (f"[[{title}]]" if array else f"[{title}]") if title else "top level", doc, rows
    for sub, p, t, d, arr in below:
        yield from key_sections(sub, p, t, d, arr)


def config_keys() -> str:
    out = []
    for heading, doc, rows in key_sections():
        out.append(f"#### `{heading}`" if heading != "top level" else "#### Top level")
        out.append("")
        if doc:
            out.append(doc[0].upper() + doc[1:] + ".")
            out.append("")
        out.append("| key | type | default | unit | meaning |")
        out.append("| --- | --- | --- | --- | --- |")
        for key, typ, default, unit, meaning in rows:
            out.append(f"| `{key}` | {typ} | `{_cell(default)}` | {_cell(unit) or '–'} | {_cell(meaning)} |")
        out.append("")
    return "\n".join(out)


# --- commands -----------------------------------------------------------------------------

def _parser():
    return build_parser()


def _subcommands(ap: argparse.ArgumentParser) -> tuple[dict, dict]:
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help for a in sub._choices_actions}
    return dict(sub.choices), helps


def commands() -> str:
    ap = _parser()
    parsers, helps = _subcommands(ap)
    out = ["| command | what it does |", "| --- | --- |"]
    for name in parsers:
        out.append(f"| [`taichi-mas {name}`](#taichi-mas-{name}) | {_cell(helps[name] or '')} |")
    return "\n".join(out) + "\n"


def _value(a: argparse.Action) -> str:
    if a.nargs == 0:
        return ""
    if a.choices:
        return " \\| ".join(map(str, a.choices))
    name = a.metavar or a.dest.upper()
    return f"{name} ..." if a.nargs in ("+", "*") else name


def flags(name: str) -> str:
    parsers, _ = _subcommands(_parser())
    p = parsers[name]
    out = ["| argument | value | default | what it does |", "| --- | --- | --- | --- |"]
    for a in p._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        arg = ", ".join(f"`{s}`" for s in a.option_strings) or f"`{_value(a)}`"
        if a.nargs == "?":
            arg += " (optional)"
        elif a.nargs == "+":
            arg += " (one or more)"
        if a.required and a.option_strings:
            arg += " (required)"
        value = _value(a) if a.option_strings else ""
        d = a.default
        default = "" if d in (None, False, [], argparse.SUPPRESS) or a.nargs == 0 else f"`{d}`"
        more = " (repeatable)" if isinstance(a, argparse._AppendAction) and "repeatable" not in (a.help or "") else ""
        help_ = (a.help or "").replace("%%", "%") + more
        out.append(f"| {arg} | {f'`{value}`' if value else ''} | {default} | {_cell(help_)} |")
    return "\n".join(out) + "\n"


# --- the file -----------------------------------------------------------------------------

def blocks() -> dict[str, str]:
    parsers, _ = _subcommands(_parser())
    out = {"commands": commands(), "config keys": config_keys()}
    out.update({f"flags {n}": flags(n) for n in parsers})
    return out


def render(text: str) -> str:
    """text with every generated block rewritten; refuses a block it does not
    know and a text that lacks one of its blocks."""
    want = blocks()
    seen = set()

    def fill(m):
        name = m.group("name")
        if name not in want:
            raise ValueError(f"docs/usage.md has a generated block {name!r} that {COMMAND} does not know "
                             f"(it writes: {', '.join(want)})")
        seen.add(name)
        return m.group(1) + "\n" + want[name].strip("\n") + "\n\n" + m.group(4)

    new = BLOCK.sub(fill, text)
    missing = [n for n in want if n not in seen]
    if missing:
        raise ValueError("docs/usage.md lacks the generated block(s) " + ", ".join(repr(n) for n in missing) +
                         ": add '<!-- BEGIN GENERATED: NAME -->' and '<!-- END GENERATED: NAME -->' lines where "
                         f"each belongs (a new command: a section of its own), then run {COMMAND}")
    return new


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=COMMAND, description="rewrite the generated blocks of docs/usage.md")
    ap.add_argument("--check", action="store_true", help="exit 1 if docs/usage.md is stale, writing nothing")
    ap.add_argument("--path", default=str(USAGE_MD), help="the file (default: this checkout's docs/usage.md)")
    args = ap.parse_args(argv)
    path = Path(args.path)
    text = path.read_text()
    new = render(text)
    if args.check:
        if new != text:
            print(f"{path} is stale: run {COMMAND}", file=sys.stderr)
            return 1
        return 0
    if new != text:
        path.write_text(new)
        print(f"rewrote {path}")
    else:
        print(f"{path} is current")
    return 0


if __name__ == "__main__":
    sys.exit(main())
