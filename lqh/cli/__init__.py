"""The ``lqh`` command line: ``field``, ``deform``, ``merge``, ``figures`` and ``bench``."""
