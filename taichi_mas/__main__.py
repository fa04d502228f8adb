"""python -m taichi_mas: the taichi-mas command."""

import sys

from .entry import main

sys.exit(main())
