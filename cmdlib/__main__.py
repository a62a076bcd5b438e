"""``python -m cmdlib``: see :mod:`cmdlib.cli`."""

import sys

from cmdlib.cli import main

if __name__ == "__main__":
    sys.exit(main())
