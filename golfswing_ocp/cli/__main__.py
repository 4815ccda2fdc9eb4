"""``python -m golfswing_ocp.cli``: the ``golfswing`` command."""

import sys

from . import main

if __name__ == "__main__":  # importing the module (API docs, the doctest finder) must not run it
    sys.exit(main())
