"""The sanitized suite: refuses to run unless the ASan runtime is really loaded in this process."""
from pathlib import Path

import pytest


@pytest.fixture(scope="session", autouse=True)
def asan_loaded():
    maps = Path("/proc/self/maps").read_text()
    assert "libasan" in maps, "run through tests/test_sanitized.py (LD_PRELOAD of the ASan runtime)"
