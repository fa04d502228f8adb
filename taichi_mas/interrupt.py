"""SIGINT and SIGTERM from the moment the taichi-mas command starts.

Taichi decorates each kernel through a function with a bare ``except:``
(taichi.lang.kernel_impl._inside_class, 1.7.4), so a Ctrl-C that lands
while the package's modules are imported raises its KeyboardInterrupt there,
where it is swallowed, and the run goes on: 3 runs in 10 finished with rc 0
after a SIGINT about 1 s in. The command's entry (taichi_mas.entry) catches
the signals before it imports anything heavy: the handler notes the signal
and raises KeyboardInterrupt as Python's would, and ``check()`` raises it
again where start-up ends (the Checkpointer's handler takes over there, or
the steps begin), so a swallowed one still stops the command.

Imports nothing of the package: it must load before Taichi does.
"""

import contextlib
import signal

_signum = 0
_caught = False  # catch() was called: this process is the command, which stops at the first signal


def catch() -> None:
    global _caught
    _caught = True
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, _note)


def _note(signum, frame) -> None:
    global _signum
    _signum = signum
    raise KeyboardInterrupt


def pending() -> int:
    """The signal noted so far (0: none)."""
    return _signum


def note(signum: int) -> None:
    """A signal another handler took (the Checkpointer's), so that the
    command's exit code names it. Only in the command: a Python session goes
    on after an interrupted run, and its next run must not stop at once."""
    global _signum
    if _caught:
        _signum = signum


def check(context: str = "") -> None:
    """Raise KeyboardInterrupt if a signal came, even one something swallowed;
    its message, "interrupted (SIGINT) " + context, says where and what was saved."""
    if _signum:
        raise KeyboardInterrupt(f"interrupted ({name()}) {context}" if context else "")


@contextlib.contextmanager
def labelled(context: str):
    """An interrupt inside, raised bare (Python's own, in a slow import or
    ti.init), gets the message "interrupted (SIGINT) " + context; one that
    already says where it came from and what was saved keeps its own."""
    try:
        yield
    except KeyboardInterrupt as e:
        if str(e):
            raise
        raise KeyboardInterrupt(f"interrupted ({name()}) {context}") from None


def name(default: int = signal.SIGINT) -> str:
    return signal.Signals(_signum or default).name


def exit_code(default: int = signal.SIGINT) -> int:
    return 128 + (_signum or default)
