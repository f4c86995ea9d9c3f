"""Shared test fixtures: the labelled data in ../shared/data, skipped when absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("FEATDET_SHARED_DATA", REPO.parent / "shared" / "data"))
PCEDNET = SHARED_DATA / "pcednet"


@pytest.fixture
def pcednet_dir() -> Path:
    """Root of the PCEDNet labelled clouds; skips the test when it is not here."""
    if not PCEDNET.is_dir():
        pytest.skip(f"labelled data not found at {PCEDNET} (set FEATDET_SHARED_DATA)")
    return PCEDNET
