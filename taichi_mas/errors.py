"""The project's errors, in one module that imports nothing, so that any
module can raise one without importing the module that usually does.

Each message names the file, key or path at fault and the fix; the CLI
prints it as one line (exit code 2 for input, 3 for a run gone wrong).
"""


class ConfigError(ValueError):
    """A scenario config that cannot run; the message says what to change.

    key: the dotted key(s) whose value is at fault (``robots.positions[2]``
    counts as ``robots.positions.2``), so that a --set that gave one of them
    is named instead of the file."""

    def __init__(self, message: str, key: str | tuple[str, ...] = ()):
        super().__init__(message)
        self.keys = (key,) if isinstance(key, str) else tuple(key)


class BudgetError(ConfigError):
    """A run that cannot fit in this machine's memory; the message gives the need, the limit and the fix."""


class SimulationError(RuntimeError):
    """The run went wrong (NaN, storage bound exceeded); the message says what to change."""


class CheckpointError(Exception):
    """A checkpoint that cannot be used: the message says why and what to do."""


__all__ = ["ConfigError", "BudgetError", "SimulationError", "CheckpointError"]
