"""Shared test fixtures: the real data beside the repository (../shared/data)."""

from __future__ import annotations

from pathlib import Path

import pytest

from core.parallel import one_numeric_thread_per_process

one_numeric_thread_per_process()   # the tests' numpy runs as the command line's and the app's (before it loads)

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = (REPO.parent / "shared" / "data").resolve()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data``; it is on every developer machine and on CI, so its absence is a failure."""
    if not SHARED_DATA.is_dir():
        pytest.fail(f"the shared data folder is missing: {SHARED_DATA}")
    return SHARED_DATA


def screenshot_folder() -> Path:
    """Where GUI tests save their screenshots: docs/screenshots when OMNISFM_UPDATE_SCREENSHOTS=1 (to
    refresh the pictures the README links), else a temporary folder, so a test run never edits the tree."""
    import os
    import tempfile

    if os.environ.get("OMNISFM_UPDATE_SCREENSHOTS") == "1":
        return REPO / "docs" / "screenshots"
    return Path(tempfile.mkdtemp(prefix="omnisfm-screenshots-"))
