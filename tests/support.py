"""Constants shared by the tests (importable: pytest puts tests/ on sys.path)."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from mbesreg.authors import AUTHORS_FLIP
from mbesreg.cube import open_cube
from mbesreg.geometry import invert_transform, make_transform, rot_z
from mbesreg.io.dotson import PATCH_FOLDER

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
#: A test split of four blocks over four seafloors (160 pings each: 4 submaps per block).
TERRAIN_SURVEY = {
    "seed": 5,
    "blocks": {
        "test": {"n_pings": 160, "origin_m": [0.0, 1500.0]},
        "test-plain": {"n_pings": 160, "origin_m": [600.0, 1500.0], "heading_deg": 0.0,
                       "terrain": "sediment_plain", "transit_s": 300.0},
        "test-waves": {"n_pings": 160, "origin_m": [1200.0, 1500.0], "terrain": "sand_waves"},
        "test-rocky": {"n_pings": 160, "origin_m": [1800.0, 1500.0], "heading_deg": 45.0,
                       "terrain": "rocky"},
    },
}  # fmt: skip
#: The terrain of each block of :data:`TERRAIN_SURVEY`'s test split.
TERRAIN_OF_BLOCK = {"test": "glacial", "test-plain": "sediment_plain",
                    "test-waves": "sand_waves", "test-rocky": "rocky"}  # fmt: skip
#: The levels whose pairs the terrain survey builds (4 submaps per block: 2, 3, 4 pairs).
TERRAIN_LEVELS = (0.6, 0.8, 1.0)


def read_pings(reader, path, chunk_pings=1000):
    """``(xyz, nav, time, blocks)`` of every ping a reader yields for ``path``."""
    blocks = list(reader.read(path, chunk_pings=chunk_pings))
    return (
        np.concatenate([b.xyz for b in blocks]),
        np.concatenate([b.nav for b in blocks]),
        np.concatenate([b.time for b in blocks]),
        blocks,
    )


def real_file(name: str) -> Path:
    """Path of a shared real sonar file, or skip the test naming the missing file."""
    import pytest

    path = REAL_MBES / name
    if not path.is_file():
        pytest.skip(f"real MBES file not found: {path} (set MBESREG_REAL_MBES)")
    return path


def write_npy_pings(folder: Path) -> list[Path]:
    """Two authors'-style arrays: 6 + 4 pings x 8 beams, depth down, zeros for no sounding."""
    files = []
    for k, n in enumerate((6, 4)):
        a = np.zeros((n, 8, 3))
        a[:, :6, 0] = 445_000.0 + 10 * k + np.arange(6)
        a[:, :6, 1] = 1_770_000.0 + np.arange(n)[:, None]
        a[:, :6, 2] = 600.0 + k
        files.append(folder / f"EM2040-{85 + k:04d}-L{k}.npy")
        np.save(files[-1], a)
    return files


# --- the authors' result files (mbesreg.authors) ---------------------------------------------
#: Where the authors' dataset sat on their machine (their result files hold full paths).
AUTHORS_ROOT = "/data/nbp22-mission2-dotson-east"


#: The known error of every written prediction, in OUR frame: 2 deg yaw and a 1 m shift.
E_AUTHORS_OURS = make_transform(rot_z(np.radians(2.0)), [0.6, 0.0, 0.8])


def patch_path(split, i):
    """The full path of a patch file as the authors' results store it."""
    return f"{AUTHORS_ROOT}/{split}/{PATCH_FOLDER}/{i}.npz"


def authors_pair(idx, src, ref, success, rng, split="test"):
    """One pair dict as ``update_results`` stores it: 1-element path lists, float32 3x4 gt."""
    yaw = rng.uniform(0.0, np.radians(10.0))
    t = np.array([rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(-2, 2)])
    T_gt = invert_transform(make_transform(rot_z(yaw), t))[:3].astype(np.float32)
    T_gt4 = np.vstack([T_gt.astype(np.float64), [0, 0, 0, 1]])
    # E in their frame, times their gt
    T_pred = AUTHORS_FLIP @ E_AUTHORS_OURS @ AUTHORS_FLIP @ T_gt4
    return {
        "idx": idx,
        "src_idx": [patch_path(split, src)],
        "ref_idx": [patch_path(split, ref)],
        "points_src": rng.normal(size=(10, 3)).astype(np.float32),
        "points_ref": rng.normal(size=(10, 3)).astype(np.float32),
        "transform_gt": T_gt,
        "transform_gt_rot": T_gt[:, :3],
        "transform_gt_trans": T_gt[:, 3:],
        "transform_pred": T_pred,
        "success": success,
        "feat_src_points": rng.normal(size=(10, 3)).astype(np.float32),
    }


def save_results(path, results, config=None):
    """Exactly the authors' save_results_to_file: ``np.savez(path, results=..., config=...,
    allow_pickle=True)``. Their numpy (1.x) took ``allow_pickle`` for one more array; numpy
    2.x takes it as its own keyword, so the spurious entry is appended here as theirs has it.
    """
    np.savez(path, results=results, config=config or {"method": "fpfh"}, allow_pickle=True)
    with zipfile.ZipFile(path, mode="a") as zf, zf.open("allow_pickle.npy", "w") as f:
        np.lib.format.write_array(f, np.asanyarray(True), allow_pickle=True)


def write_dotson_release(cube_path, root) -> int:
    """A DotsonEast-like release of a cube's test split under ``root``: 100-ping patches every
    20 pings, valid beams only, float32 absolute UTM with depth down, the authors' npz keys.
    Returns the number of patches."""
    cube = open_cube(cube_path)
    a, b = cube.split_ranges()["test"]
    xyz = cube.xyz[a:b]
    d = root / "test" / PATCH_FOLDER
    d.mkdir(parents=True)
    for i, p0 in enumerate(range(0, xyz.shape[0] - 100 + 1, 20)):
        block = xyz[p0 : p0 + 100].reshape(-1, 3)
        block = block[np.all(np.isfinite(block), axis=1)].copy()
        block[:, 2] *= -1.0  # the release stores depth positive down
        np.savez(d / f"{i}.npz", submap=block.astype(np.float32), idx=i, ping_id_start=p0,
                 ping_id_end=p0 + 100, beam_id_start=0, beam_id_end=400, start_filename=77,
                 start_id_in_file=p0, end_filename=77, end_id_in_file=p0 + 100)  # fmt: skip
    return i + 1


def assert_written_twice_identically(write, tmp_path: Path, min_png: int = 5000) -> None:
    """``write(png, pdf)`` twice (a figure's writer): non-trivial PNG and PDF files with
    identical bytes and no dates or matplotlib version in the PDF."""
    out = []
    for run in ("a", "b"):
        png, pdf = tmp_path / run / "fig.png", tmp_path / run / "fig.pdf"
        png.parent.mkdir(parents=True, exist_ok=True)
        write(png, pdf)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert pdf.read_bytes()[:5] == b"%PDF-"
        assert png.stat().st_size > min_png
        assert pdf.stat().st_size > 3000
        out.append((png.read_bytes(), pdf.read_bytes()))
    assert out[0][0] == out[1][0], "PNG differs between renders"
    assert out[0][1] == out[1][1], "PDF differs between renders"
    assert b"CreationDate" not in out[0][1]
    assert b"Matplotlib" not in out[0][1]
