"""Which raw files make up a survey, in which order, and which split each belongs to.

Two sources (``survey.source`` in the config):

* ``simulator``: the files the built-in simulator wrote, listed with their splits in its
  ``survey.json``;
* ``files``: the user's own files (``survey.files``: paths or glob patterns). Each split in
  ``survey.splits`` is either ``"*"`` (every file) or a list of inclusive file-id ranges
  ``[[first, last], ...]``, the id being the number after the sonar name in Kongsberg-style
  names (``EM2040-0070-...`` is file 70), as in the DotsonEast split (train 12-76, test
  77-84, val 85-95). ``survey.ping_splits`` instead cuts the concatenated pings into
  ranges (one line as train / val / test blocks): every file is read and has no split of
  its own; the cube gives each ping its range's split.

Files are concatenated in name order (protocol section 1). Each file also carries tags
for the cube (:attr:`SurveyFiles.tags_of`): its ``block`` (the simulator's block; a user's
file: its split) and its ``terrain`` (the simulator block's seafloor; a user's file:
:func:`terrain_label`, ``survey.terrain`` or else the survey's name).
"""

from __future__ import annotations

import glob
import json
from dataclasses import dataclass, field
from pathlib import Path

from .cube import file_id_from_name
from .simulate.presets import canonical_terrain

__all__ = ["SurveyFiles", "resolve_files", "split_by_file_id", "terrain_label"]


@dataclass
class SurveyFiles:
    files: list[Path]
    split_of: dict[str, str | None]
    epsg: int | None = None
    sonar: str | None = None
    n_beams: int | None = None
    #: file path -> ``{"block": ..., "terrain": ...}`` (recorded in the cube's source files)
    tags_of: dict[str, dict] = field(default_factory=dict)


def terrain_label(survey: dict) -> str:
    """The terrain name of a user's survey (``survey.terrain``, else ``survey.name``)."""
    return str(survey.get("terrain") or survey.get("name") or "survey")


def split_by_file_id(path: Path, splits: dict) -> str | None:
    """The split of a file under a ``{split: "*" | [[lo, hi], ...]}`` mapping (or None)."""
    fid = file_id_from_name(path)
    hits = []
    for name, spec in splits.items():
        if spec == "*":
            hits.append(name)
            continue
        ranges = [spec] if spec and not isinstance(spec[0], list | tuple) else spec
        if fid is not None and any(int(lo) <= fid <= int(hi) for lo, hi in ranges):
            hits.append(name)
    if len(hits) > 1:
        raise ValueError(f"{path}: file belongs to several splits ({', '.join(hits)})")
    return hits[0] if hits else None


def resolve_files(survey: dict, raw_dir: str | Path | None = None) -> SurveyFiles:
    """The survey's raw files, in name order, with each file's split.

    ``survey`` is the config's ``survey`` section; ``raw_dir`` is the simulator's output
    folder when ``survey.source`` is ``simulator``.
    """
    source = survey.get("source", "simulator")
    if source == "simulator":
        if raw_dir is None:
            raise ValueError("the simulator source needs the simulator's output folder")
        raw_dir = Path(raw_dir)
        desc_path = raw_dir / "survey.json"
        if not desc_path.is_file():
            raise FileNotFoundError(f"{desc_path}: the simulator's survey description is missing")
        desc = json.loads(desc_path.read_text())
        entries = sorted(desc["files"], key=lambda e: e["name"])
        files = [raw_dir / e["name"] for e in entries]
        # a survey.json of an older simulator has no per-file tags: its one terrain
        default = canonical_terrain((desc.get("config") or {}).get("terrain") or "glacial")
        return SurveyFiles(
            files=files,
            split_of={str(raw_dir / e["name"]): e["split"] for e in entries},
            epsg=desc.get("epsg"),
            sonar=desc.get("sonar"),
            n_beams=desc.get("n_beams"),
            tags_of={
                str(raw_dir / e["name"]): {
                    "block": e.get("block") or e["split"],
                    "terrain": e.get("terrain") or default,
                }
                for e in entries
            },
        )
    if source != "files":
        raise ValueError(f"unknown survey.source {source!r} (simulator or files)")
    patterns = survey.get("files") or []
    if not patterns:
        raise ValueError("survey.source is 'files' but survey.files lists nothing")
    found: list[Path] = []
    for pat in patterns:
        matches = sorted(glob.glob(str(pat)))
        if not matches:
            raise FileNotFoundError(f"{pat}: no raw file matches")
        found.extend(Path(m) for m in matches)
    files = sorted(set(found), key=lambda p: (p.name, str(p)))
    label = terrain_label(survey)
    if survey.get("ping_splits"):  # the splits are ping ranges: every file, no file split
        split_of = {str(f): None for f in files}
        return SurveyFiles(files=files, split_of=split_of,
                           tags_of={str(f): {"terrain": label} for f in files})  # fmt: skip
    splits = survey.get("splits") or {}
    split_of = {str(f): split_by_file_id(f, splits) for f in files}
    if not any(split_of.values()):
        raise ValueError("no raw file falls in any split (check survey.splits)")
    tags_of = {f: {"block": s, "terrain": label} for f, s in split_of.items() if s}
    return SurveyFiles(files=files, split_of=split_of, tags_of=tags_of)
