import os
from pathlib import Path

import numpy as np
import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared" / "meshes"
# The library finds real meshes only through $LQH_MESHES (or an explicit argument); the tests,
# and the commands they start, use ../shared/meshes when it is there.
if SHARED.is_dir():
    os.environ.setdefault("LQH_MESHES", str(SHARED))


def shared_mesh(name):
    """Path of a mesh in ../shared/meshes, or skip the test with the reason."""
    path = SHARED / name
    if not path.exists():
        pytest.skip(f"real test meshes not found at {SHARED} (they exist in CI beside the project)")
    return path


def pytest_collection_modifyitems(config, items):
    if os.environ.get("LQH_SLOW") or config.getoption("-m"):
        return
    skip = pytest.mark.skip(reason="slow check; run with LQH_SLOW=1 (or -m slow)")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True, scope="session")
def _demo_cache(tmp_path_factory):
    """Demo meshes the app and the figures generate go to a folder of the test run, never the user's cache."""
    if "LQH_CACHE" not in os.environ:
        os.environ["LQH_CACHE"] = str(tmp_path_factory.mktemp("lqh-cache"))
    yield


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


# Hypothesis profiles for tests/test_fuzz.py: "ci" (the default, short) and
# "long" (HYPOTHESIS_PROFILE=long, or LQH_SLOW=1). Solves have no deadline:
# their time depends on the machine and on the random mesh.
try:
    from hypothesis import HealthCheck, settings

    _common = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
                   print_blob=True)
    settings.register_profile("ci", max_examples=25, **_common)
    settings.register_profile("long", max_examples=400, **_common)
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE") or ("long" if os.environ.get("LQH_SLOW") else "ci"))
except ImportError:  # pragma: no cover - hypothesis is a test dependency
    pass
