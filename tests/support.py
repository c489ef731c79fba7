"""Constants shared by the tests (importable: pytest puts tests/ on sys.path)."""

from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The shared real sonar files (configurable: MBESREG_REAL_MBES).
REAL_MBES = Path(os.environ.get("MBESREG_REAL_MBES", ROOT.parent / "shared" / "real-mbes"))

SMALL_SURVEY = {
    "seed": 3,
    "blocks": {
        "train": {"n_pings": 120, "origin_m": [0.0, 0.0], "line_length_m": 500.0},
        "test": {"n_pings": 260, "origin_m": [0.0, 1500.0], "line_length_m": 600.0},
    },
}
LEVELS = (0.2, 0.4, 0.6, 0.8, 1.0)


def real_file(name: str) -> Path:
    """Path of a shared real sonar file, or skip the test naming the missing file."""
    import pytest

    path = REAL_MBES / name
    if not path.is_file():
        pytest.skip(f"real MBES file not found: {path} (set MBESREG_REAL_MBES)")
    return path
