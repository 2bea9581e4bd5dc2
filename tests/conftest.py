import os
from pathlib import Path

import numpy as np
import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared" / "meshes"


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


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
