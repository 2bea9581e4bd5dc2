"""``python -m lqh.app``: the interactive app."""
import sys

from lqh.app.launch import main

if __name__ == "__main__":
    sys.exit(main())
