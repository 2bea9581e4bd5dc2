#!/usr/bin/env python
"""lqh interactive app: ``python app.py [MESH]`` (same as the ``lqh-app`` command).

See ``python app.py --help`` and :mod:`lqh.app`.
"""
import sys

from lqh.app.launch import main

if __name__ == "__main__":
    sys.exit(main())
