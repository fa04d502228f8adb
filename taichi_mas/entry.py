"""The taichi-mas command: signals caught first (taichi_mas/interrupt.py),
then the CLI, whose imports compile nothing but take a second."""

import sys

from . import interrupt


def main() -> int:
    interrupt.catch()
    try:
        from .cli import main as cli_main

        return cli_main()
    except KeyboardInterrupt as e:  # before the CLI's own handling starts (or after it ends)
        print(str(e) or f"interrupted ({interrupt.name()}) while starting; nothing was saved", file=sys.stderr)
        return interrupt.exit_code()


if __name__ == "__main__":
    sys.exit(main())
