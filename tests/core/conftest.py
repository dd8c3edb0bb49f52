# SPDX-License-Identifier: GPL-3.0-or-later
"""Shared fixtures of tests/core (plain Python + numpy, no bpy).

``shared_data``: the folder of real third-party shapes, ../shared/data next to the
repository (never copied into it); tests that use it are skipped with the reason when it
is absent, as on a user's machine. SLICE_RIG_DATA overrides the location.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
SHARED_DATA = Path(os.environ.get("SLICE_RIG_DATA") or REPO_ROOT.parent / "shared" / "data")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real shapes not found at {SHARED_DATA} (set SLICE_RIG_DATA to their folder to run these)")
    return SHARED_DATA
