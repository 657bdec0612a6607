"""Shared pytest set-up: the sanitized suite runs only in its own process (see test_sanitized.py); shared fixtures."""
import os

import pytest

collect_ignore = [] if os.environ.get("SEAGR_SANITIZED") == "1" else ["sanitized"]


@pytest.fixture
def frames(tmp_path):
    """A folder with one empty-room JPEG: run needs a source; no badge, no face."""
    import cv2

    from seagr.sim.scene import background
    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "f0001.jpg"), background())
    return folder
