"""The scenario configs that ship with taichi-mas.

This folder is installed as the package ``taichi_mas.configs`` (pyproject.toml
maps it), so that ``taichi-mas paper`` and the benchmarks find their configs
from a wheel as from a checkout.
"""

from pathlib import Path

DIR = Path(__file__).resolve().parent


def path(name: str) -> Path:
    """The shipped config `name` (e.g. "paper_icma05.toml")."""
    return DIR / name
