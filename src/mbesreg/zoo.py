"""The model zoo: trained checkpoints shipped in the repository's ``models/`` folder.

Layout of a zoo folder::

    models/zoo.json            index: one entry per model (see :func:`zoo_entry`)
    models/<name>.pt           a slim checkpoint (our format; weights, architecture, profile,
                               training voxel size and configuration; no optimiser state)
    models/<name>.json         its provenance (mbesreg.learned.train.write_provenance) plus
                               the zoo file's sha256
    models/README.md           the index as a table (between the ``zoo-table`` markers)

:func:`update_zoo` exports the checkpoints of a training run (``results/<survey>/models``,
config/train-cpu.yaml) into the zoo and reports, per model, how close the new weights come
to the shipped ones (identical file, or the largest absolute difference of any weight).
:func:`check_zoo` verifies every file against the index (sha256, that it loads into the
architecture of its profile, finite features on a synthetic pair).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from ._atomic import atomic_file
from .learned.checkpoint import CHECKPOINT_FORMAT, load_checkpoint, save_checkpoint, sha256_file
from .learned.weights import load_model

__all__ = [
    "INDEX_NAME",
    "ZooError",
    "check_profile",
    "check_zoo",
    "export_checkpoint",
    "read_index",
    "update_zoo",
    "zoo_entry",
]

INDEX_NAME = "zoo.json"
_TABLE_BEGIN = "<!-- zoo-table:begin -->"
_TABLE_END = "<!-- zoo-table:end -->"


class ZooError(ValueError):
    """A zoo file that does not match its index or its profile."""


def _profile_arch(method: str, profile: str) -> dict:
    """The architecture ``profile`` gives ``method``, as a checkpoint records it.

    The method's package answers through its ``profile_arch(profile)``, from its profile
    table, without building a network.
    """
    from importlib import import_module

    from .learned.checkpoint import LEARNED_PACKAGES

    if method not in LEARNED_PACKAGES:
        raise ZooError(f"unknown learned method {method!r}")
    package = import_module(f"mbesreg.learned.{method}")
    try:
        arch = package.profile_arch(profile)
    except ValueError as e:
        raise ZooError(f"unknown {method} profile {profile!r}: {e}") from e
    return json.loads(json.dumps(arch))  # as a checkpoint stores it (lists, not tuples)


def check_profile(model, profile: str, path: str | Path) -> None:
    """Raise :class:`ZooError` naming ``path`` unless ``model`` has ``profile``'s architecture.

    Only the parts the profile fixes are compared (for DGR the inlier network; its FCGF is
    the one it was trained on).
    """
    method = getattr(model, "method", None) or ("dgr" if hasattr(model, "inlier") else "fcgf")
    want = _profile_arch(method, profile)
    arch = json.loads(json.dumps(model.arch))
    have = {k: arch.get(k) for k in want}
    if have != want:
        diff = sorted(
            k
            for k in set(_flat(want)) | set(_flat(have))
            if _flat(want).get(k) != _flat(have).get(k)
        )
        raise ZooError(
            f"{path}: the weights do not fit the {method} profile {profile!r} "
            f"(file profile {getattr(model, 'profile', 'custom')!r}; differs in {', '.join(diff)})"
        )


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = list(v) if isinstance(v, tuple | list) else v
    return out


def export_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """A slim copy of a training checkpoint: the selected weights and what rebuilds them."""
    payload = load_checkpoint(src)
    if payload.get("format") != CHECKPOINT_FORMAT:
        raise ZooError(f"{src}: not an mbesreg checkpoint")
    model = load_model(src, "cpu")
    extra = {"best": payload.get("best"), "source_sha256": sha256_file(src)}
    return save_checkpoint(dst, model, epoch=payload.get("epoch"), config=payload.get("config"),
                           extra=extra)  # fmt: skip


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path)["model_state"]


def _max_abs_diff(a: dict, b: dict) -> float:
    if set(a) != set(b) or any(a[k].shape != b[k].shape for k in a):
        return math.inf
    diffs = [
        float((a[k].double() - b[k].double()).abs().max()) if a[k].numel() else 0.0
        for k in a
        if a[k].is_floating_point()
    ]
    return max(diffs, default=0.0)


def zoo_entry(name: str, file: Path, provenance: dict) -> dict:
    """One index entry: method, profile, parameters, voxel size, training data and time,
    the selected epoch's validation IR / FMR, the file and its sha256."""
    model = load_model(file, "cpu")
    params = sum(p.numel() for p in model.parameters())
    if getattr(model, "method", "") == "dgr":
        params = sum(p.numel() for p in model.inlier.parameters())
    log = provenance.get("train_log") or []
    best = next((r for r in log if r.get("epoch") == provenance.get("best_epoch")), {})
    return {
        "name": name,
        "method": model.method,
        "profile": model.profile,
        "parameters": int(params),
        "voxel_size_m": model.voxel_size_m,
        "file": file.name,
        "sha256": sha256_file(file),
        "train_pairs": provenance.get("train_pairs"),
        "val_pairs": provenance.get("val_pairs"),
        "seed": provenance.get("seed"),
        "commit": provenance.get("commit"),
        "epochs": provenance.get("epochs"),
        "best_epoch": provenance.get("best_epoch"),
        "train_time_s": provenance.get("epoch_time_s"),
        "threads": provenance.get("threads"),
        "val_ir": best.get("val_ir"),
        "val_fmr": best.get("val_fmr"),
        "val_succ_rate": best.get("val_succ_rate"),
    }


def read_index(zoo_dir: str | Path) -> dict[str, dict]:
    """The zoo's index (name -> entry); an empty dict when there is none."""
    path = Path(zoo_dir) / INDEX_NAME
    if not path.is_file():
        return {}
    return {e["name"]: e for e in json.loads(path.read_text())["models"]}


def _write_index(zoo_dir: Path, index: dict[str, dict]) -> None:
    text = json.dumps({"models": [index[k] for k in sorted(index)]}, indent=2) + "\n"
    with atomic_file(zoo_dir / INDEX_NAME) as tmp:
        Path(tmp).write_text(text)
    readme = zoo_dir / "README.md"
    if readme.is_file():
        s = readme.read_text()
        if _TABLE_BEGIN in s and _TABLE_END in s:
            head, rest = s.split(_TABLE_BEGIN, 1)
            _, tail = rest.split(_TABLE_END, 1)
            table = _table(index)
            with atomic_file(readme) as tmp:
                Path(tmp).write_text(f"{head}{_TABLE_BEGIN}\n{table}{_TABLE_END}{tail}")


def _pct(x) -> str:
    return "-" if x is None else f"{100 * float(x):.1f} %"


def _table(index: dict[str, dict]) -> str:
    lines = [
        "| model | method | profile | parameters | voxel | training data | training time "
        "(1 core) | val IR | val FMR | val success | sha256 |",
        "|---|---|---|---:|---:|---|---:|---:|---:|---:|---|",
    ]
    for name in sorted(index):
        e = index[name]
        data = "; ".join(
            str(d).split("|levels")[0].replace("results/", "").replace("|", " ")
            for d in e["train_pairs"] or []
        )
        minutes = "-" if e["train_time_s"] is None else f"{e['train_time_s'] / 60:.1f} min"
        voxel = "-" if e["voxel_size_m"] is None else f"{e['voxel_size_m']} m"
        lines.append(
            f"| `{e['file']}` | {e['method']} | {e['profile']} | {e['parameters']:,} | "
            f"{voxel} | {data} ({e['epochs']} epochs, best {e['best_epoch']}) | "
            f"{minutes} | {_pct(e['val_ir'])} | {_pct(e['val_fmr'])} | "
            f"{_pct(e['val_succ_rate'])} | `{e['sha256'][:16]}…` |"
        )
    return "\n".join(lines) + "\n"


def update_zoo(
    models_dir: str | Path, zoo_dir: str | Path, names: dict[str, str] | None = None
) -> list[str]:
    """Export the trained methods of ``models_dir`` (``<method>/checkpoint.pt`` and
    ``provenance.json``) into ``zoo_dir``; returns one comparison line per model.

    ``names`` maps a trained method's folder to its zoo name (default: ``<folder>-<profile>``).
    """
    models_dir, zoo_dir = Path(models_dir), Path(zoo_dir)
    zoo_dir.mkdir(parents=True, exist_ok=True)
    index = read_index(zoo_dir)
    report = []
    folders = sorted(p.parent for p in models_dir.glob("*/checkpoint.pt"))
    if not folders:
        raise ZooError(f"{models_dir}: no trained models (<method>/checkpoint.pt)")
    for folder in folders:
        prov_path = folder / "provenance.json"
        if not prov_path.is_file():
            raise ZooError(f"{folder}: no provenance.json next to the checkpoint")
        prov = json.loads(prov_path.read_text())
        profile = prov["params"]["profile"]
        name = (names or {}).get(folder.name, f"{folder.name}-{profile}")
        dst = zoo_dir / f"{name}.pt"
        # a fixed temporary name: the checkpoint's zip records it (save_checkpoint), so that
        # an export of the same weights is byte-identical to the shipped file
        with atomic_file(dst, tmp_name=f".{name}.pt.new") as tmp:
            export_checkpoint(folder / "checkpoint.pt", tmp)
            if dst.is_file():
                same = sha256_file(dst) == sha256_file(tmp)
                diff = 0.0 if same else _max_abs_diff(_weights(dst), _weights(tmp))
                report.append(
                    f"{name}: identical to the shipped file"
                    if same
                    else f"{name}: differs from the shipped file; largest weight difference "
                    f"{diff:.3g}"
                )
            else:
                report.append(f"{name}: new")
        entry = zoo_entry(name, dst, prov)
        prov_out = {**prov, "zoo_file": dst.name, "zoo_sha256": entry["sha256"]}
        with atomic_file(zoo_dir / f"{name}.json") as t:
            Path(t).write_text(json.dumps(prov_out, indent=2, sort_keys=True) + "\n")
        index[name] = entry
    _write_index(zoo_dir, index)
    return report


def check_zoo(zoo_dir: str | Path) -> list[str]:
    """Check every model of the index; returns one line per model, raises on a problem."""
    from .learned.data import make_synthetic_pair
    from .methods import MethodContext, get_adapter

    zoo_dir = Path(zoo_dir)
    index = read_index(zoo_dir)
    if not index:
        raise ZooError(f"{zoo_dir}: no {INDEX_NAME}")
    pair = make_synthetic_pair(0, n_points=7000)  # a benchmark cloud (BathyNN needs 5110)
    lines = []
    for name, e in sorted(index.items()):
        path = zoo_dir / e["file"]
        model = load_model(path, "cpu", sha256=e["sha256"])
        check_profile(model, e["profile"], path)
        f = np.asarray(
            get_adapter(e["method"]).features(pair.points_src, None, MethodContext(model=model))
        )
        if f.ndim != 2 or len(f) != len(pair.points_src) or not np.isfinite(f).all():
            raise ZooError(f"{path}: features are not finite (N, D) per point")
        norms = np.linalg.norm(f, axis=1)
        lines.append(
            f"{name}: sha256 ok, {e['method']} {e['profile']}, {len(norms)} points, "
            f"{f.shape[1]}-d features (norm {norms.min():.3f}-{norms.max():.3f})"
        )
    return lines
