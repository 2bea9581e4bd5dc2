"""``python -m lqh``: the ``lqh`` command line."""
import sys

from lqh.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
