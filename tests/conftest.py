"""Shared fixtures: two small simulated surveys, each built once per test session.

``small_survey`` (a 260-ping test block) and ``terrain_survey`` (a test split of four
blocks over four seafloors) go through the same stage functions the workflow calls:
simulator -> NaviEdit XYZ files -> cube -> submaps -> pairs.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from support import LEVELS, SMALL_SURVEY, TERRAIN_LEVELS, TERRAIN_SURVEY

from mbesreg.cube import write_cube
from mbesreg.io import get_reader
from mbesreg.pairs import PairConfig, build_pairs
from mbesreg.simulate.survey import simulate_survey
from mbesreg.submaps import build_submaps
from mbesreg.survey_files import resolve_files


class Survey:
    """Paths of the session's small survey."""

    def __init__(self, root: Path):
        self.root = root
        self.raw = root / "raw"
        self.cube = root / "cube" / "pings.zarr"
        self.submaps = root / "submaps"

    def pairs(self, split: str, overlap: float) -> tuple[Path, Path]:
        d = self.root / "pairs" / split / f"overlap~{overlap:.1f}"
        return d / "pairs.parquet", d / "clouds.zarr"


def build_small_survey(root: Path, simulator=None, levels=LEVELS) -> Survey:
    s = Survey(root)
    simulate_survey(simulator or SMALL_SURVEY, s.raw, progress=False)
    sf = resolve_files({"source": "simulator"}, s.raw)
    write_cube(
        s.cube,
        sf.files,
        get_reader("xyz", n_beams=sf.n_beams, epsg=sf.epsg, sonar=sf.sonar),
        survey="small",
        split_of_file=lambda f: sf.split_of[str(f)],
        tags_of_file=lambda f: sf.tags_of[str(f)],
        progress=False,
    )
    build_submaps(
        s.cube, s.submaps / "manifest.parquet", s.submaps / "submaps.zarr", progress=False
    )
    for r in levels:
        build_pairs(s.submaps, "test", r, *s.pairs("test", r), PairConfig(), progress=False)
    return s


@pytest.fixture
def one_torch_thread():
    """One torch thread for the test (restored after): the learned-method modules use it
    (``pytestmark``) so their numbers do not depend on the machine's core count."""
    import torch

    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(prev)


@pytest.fixture(scope="session")
def small_survey(tmp_path_factory) -> Survey:
    return build_small_survey(tmp_path_factory.mktemp("small_survey"))


@pytest.fixture(scope="session")
def terrain_survey(tmp_path_factory) -> Survey:
    root = tmp_path_factory.mktemp("terrain_survey")
    return build_small_survey(root, TERRAIN_SURVEY, TERRAIN_LEVELS)
