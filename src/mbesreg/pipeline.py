"""Stage functions the workflow's scripts call (each one reads and writes files).

Every function writes its outputs atomically (temporary name, rename when complete), so a
failed job leaves nothing half-written behind.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd

from ._atomic import atomic_file
from .cube import write_cube
from .io import detect_format, get_reader
from .metrics import evaluate_predictions
from .pairs import PAIR_COLUMNS_IN_METRICS, open_pairs
from .survey_files import resolve_files

__all__ = [
    "build_cube",
    "collect_method_metrics",
    "compute_method_metrics",
    "compute_metrics",
    "example_pair_figure",
    "gather_method_predictions",
    "import_method_predictions",
    "import_weights",
    "train_model",
]

log = logging.getLogger(__name__)


def build_cube(survey: dict, raw_dir: str | Path | None, output: str | Path):
    """Read the survey's raw files (simulator output or the user's files) into the cube."""
    sf = resolve_files(survey, raw_dir)
    fmt = "xyz" if survey["source"] == "simulator" else survey.get("format", "auto")
    if fmt == "auto":
        kinds = {detect_format(f) for f in sf.files}
        if len(kinds) != 1:
            raise ValueError(f"survey.files mix formats ({', '.join(sorted(kinds))})")
        fmt = kinds.pop()
    options = {}
    epsg = survey.get("epsg") or sf.epsg
    n_beams = survey.get("n_beams") or sf.n_beams
    if fmt in ("xyz", "npy"):
        options["epsg"] = epsg
    if fmt == "xyz":
        options["n_beams"] = n_beams or 400
        options["sonar"] = survey.get("sonar") or sf.sonar or "unknown"
    reader = get_reader(fmt, **options)
    log.info("cube of %d %s file(s) -> %s", len(sf.files), fmt, output)
    return write_cube(
        output,
        sf.files,
        reader,
        survey=survey["name"],
        split_of_file=lambda f: sf.split_of[str(f)],
        tags_of_file=lambda f: sf.tags_of.get(str(f), {}),
        n_beams=n_beams,
        epsg=epsg,
        sonar=survey.get("sonar") or sf.sonar,
        extra_attrs={"survey_source": survey["source"], "reader": fmt},
        ping_splits={k: tuple(v) for k, v in (survey.get("ping_splits") or {}).items()} or None,
    )


def compute_metrics(
    pairs_path,
    clouds_path,
    predictions_path,
    out_path,
    *,
    resolution_m: float = 2.0,
    distance_scale: float = 1.0,
) -> pd.DataFrame:
    """Per-pair metrics of one prediction file (protocol section 5).

    Each row also carries its pair's :data:`~mbesreg.pairs.PAIR_COLUMNS_IN_METRICS`
    (terrain, block, registrability) from ``pairs.parquet``, after ``pair_id``.
    """
    data = open_pairs(pairs_path, clouds_path)
    preds = pd.read_parquet(predictions_path)
    df = evaluate_predictions(
        data.table,
        data.src[...],
        data.ref[...],
        preds,
        resolution=resolution_m,
        progress=True,
        distance_scale=distance_scale,
    )
    carried = [c for c in PAIR_COLUMNS_IN_METRICS if c in data.table.columns]
    for j, c in enumerate(carried):  # rows are in pairs.parquet's order
        df.insert(1 + j, c, data.table[c].to_numpy())
    with atomic_file(out_path) as tmp:
        df.to_parquet(tmp, index=False)
    return df


def gather_method_predictions(entries: list[dict]) -> None:
    """Gather one method's prediction shards into one predictions file per level.

    ``entries``: dicts with the ``pairs`` and ``predictions`` paths of each level and its
    ``shards`` (in order); each level's rows come out in the order of its pairs file.
    """
    from .predict import gather_predictions

    for e in entries:
        pair_ids = pd.read_parquet(e["pairs"], columns=["pair_id"])["pair_id"]
        gather_predictions(e["shards"], e["predictions"], pair_ids)


def import_method_predictions(method: str, entries: list[dict]) -> None:
    """Check and convert an external method's prediction files, one per level.

    ``entries``: dicts with the ``pairs`` and ``predictions`` paths of each level and its
    ``external`` predictions file; with ``external_format`` ``authors``, a folder of the
    authors' result files, matched through the submaps ``manifest``
    (:func:`mbesreg.authors.import_authors_results`); otherwise our predictions format or
    CSV (:func:`mbesreg.evaluate.import_predictions`).
    """
    for e in entries:
        if e.get("external_format") == "authors":
            from .authors import import_authors_results

            _, report = import_authors_results(
                e["external"], e["pairs"], e["manifest"], e["predictions"], method=method
            )
            print(f"{method} {e['split']} {e['overlap']}: {report.summary()}", flush=True)
        else:
            from .evaluate import import_predictions

            import_predictions(e["external"], e["pairs"], e["predictions"], method=method)


def compute_method_metrics(
    method: str,
    entries: list[dict],
    out_path,
    *,
    resolution_m: float = 2.0,
    distance_scale: float = 1.0,
) -> pd.DataFrame:
    """Score one method at every (split, level), in one job.

    ``entries``: dicts with ``split``, ``overlap`` and the ``pairs``, ``clouds``,
    ``predictions`` and ``metrics`` paths of each level. Each level's metrics go to its
    ``metrics`` path, all of them (with the runtimes joined) to ``out_path``.
    """
    for e in entries:
        compute_metrics(
            e["pairs"],
            e["clouds"],
            e["predictions"],
            e["metrics"],
            resolution_m=resolution_m,
            distance_scale=distance_scale,
        )
    return collect_method_metrics(method, entries, out_path)


def collect_method_metrics(method: str, entries: list[dict], out_path) -> pd.DataFrame:
    """One method's per-pair metrics of every (split, level), with the runtimes joined.

    ``entries``: dicts with ``split``, ``overlap``, ``metrics`` and ``predictions`` paths.
    """
    frames = []
    for e in entries:
        m = pd.read_parquet(e["metrics"])
        p = pd.read_parquet(e["predictions"], columns=["pair_id", "status", "runtime_s"])
        m = m.merge(p, on="pair_id", how="left", validate="one_to_one")
        m.insert(0, "overlap", float(e["overlap"]))
        m.insert(0, "split", e["split"])
        m.insert(0, "method", method)
        frames.append(m)
    df = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    if len(df):
        df["effective_overlap"] = np.round(0.5 * df["overlap"], 2)
    with atomic_file(out_path) as tmp:
        df.to_parquet(tmp, index=False)
    return df


def _in_model_units(fn, scale: float):
    """A feature function that sees its points divided by ``scale``."""

    from .length_scale import to_model_units

    def features(points):
        return fn(to_model_units(np.asarray(points, dtype=np.float64), scale))

    return features


def example_pair_figure(
    pairs_path,
    clouds_path,
    methods: dict,
    png_path,
    pdf_path,
    *,
    index: int,
    tsne_points: int = 1500,
    seed: int = 0,
    resolution_m: float = 2.0,
    threads: int = 1,
    length_scale: float = 1.0,
) -> None:
    """The example-pair figure: each method's prediction, error map and feature t-SNE.

    ``methods`` maps a method to ``{adapter, params, predictions, model}``; feature-based
    methods get their descriptors from their adapter's ``features`` function (a learned
    method's model is loaded on the CPU from ``model``, and sees the clouds divided by
    ``length_scale``, as in the benchmark).
    """
    from .figures import adapter_feature_function, write_example_pair_figure
    from .methods import adapter_info, get_adapter

    feature_fns = {}
    for m, spec in methods.items():
        info = adapter_info(spec["adapter"])
        if not info.feature_based:
            continue
        model = None
        if info.learned:
            model = get_adapter(spec["adapter"]).load_model(spec["model"], spec["params"], "cpu")
        elif info.loads_model:
            model = get_adapter(spec["adapter"]).load_model(spec["params"], "cpu")
        fn = adapter_feature_function(spec["adapter"], spec["params"], model=model)
        if fn is not None and info.learned and float(length_scale) != 1.0:
            fn = _in_model_units(fn, float(length_scale))
        if fn is not None:
            feature_fns[m] = fn
    write_example_pair_figure(
        pairs_path,
        clouds_path,
        {m: spec["predictions"] for m, spec in methods.items()},
        png_path,
        pdf_path,
        index=index,
        feature_fns=feature_fns,
        resolution=resolution_m,
        tsne_points=tsne_points,
        seed=seed,
        threads=threads,
    )


def train_model(
    adapter: str,
    train_pairs: list,
    val_pairs: list,
    checkpoint_path,
    params: dict | None,
    *,
    device: str = "auto",
    seed: int = 0,
    fcgf_checkpoint=None,
    threads: int = 1,
    init_checkpoint=None,
    init_sha256: str | None = None,
    length_scale: float = 1.0,
    max_minutes: float | None = None,
) -> dict:
    """Train a learned method; its outputs go next to ``checkpoint_path``.

    ``train_pairs`` and ``val_pairs`` are lists of (pairs.parquet, clouds.zarr) paths;
    ``train_pairs`` may instead be a dict ``{"submaps": manifest path, "levels": [...],
    "pairs": the config's pairs section}``: the train split's pairs drawn afresh every epoch
    from the submaps (:class:`~mbesreg.learned.data.SubmapPairs`). The folder also receives
    ``config.json``, ``train_log.csv`` and ``train_log.png``; an interrupted run resumes from
    ``checkpoint.partial.pt`` there.

    Fine-tuning: ``init_checkpoint`` (a checkpoint of the same method, e.g. the zoo's; with
    ``init_sha256`` its digest must match) starts the training from its weights, and
    ``max_minutes`` stops it at an epoch boundary within that budget
    (:func:`mbesreg.learned.train.train`'s ``time_limit_s``). ``length_scale``: the survey's
    ``protocol.length_scale``; every training and validation pair is divided by it
    (:class:`~mbesreg.learned.data.ScaledPairs`), so the model learns at the size it
    predicts at. Raises :class:`~mbesreg.learned.checkpoint.ChecksumError` (a ValueError)
    naming the file for a digest that does not match.
    """
    from .learned.data import ScaledPairs, as_pair_set
    from .learned.train import train

    if isinstance(train_pairs, dict):
        from .learned.data import SubmapPairs
        from .pairs import pair_config

        train_pairs = [
            SubmapPairs(
                Path(train_pairs["submaps"]).parent,
                "train",
                train_pairs["levels"],
                pair_config(train_pairs.get("pairs") or {}),
            )
        ]
    if float(length_scale) != 1.0:
        train_pairs = [ScaledPairs(as_pair_set(train_pairs), length_scale)]
        val_pairs = [ScaledPairs(as_pair_set(val_pairs), length_scale)]
    out_dir = Path(checkpoint_path).parent
    summary = train(
        adapter,
        train_pairs,
        val_pairs,
        out_dir,
        params,
        device=device,
        seed=seed,
        init_checkpoint=init_checkpoint,
        init_sha256=init_sha256 or None,
        fcgf_checkpoint=fcgf_checkpoint,
        threads=threads,
        time_limit_s=None if max_minutes is None else 60.0 * float(max_minutes),
    )
    if Path(summary["checkpoint"]).resolve() != Path(checkpoint_path).resolve():
        raise RuntimeError(f"training wrote {summary['checkpoint']}, not {checkpoint_path}")
    return summary


def import_weights(
    weights_path, checkpoint_path, sha256: str | None = None, *, profile: str | None = None
) -> None:
    """Check user-supplied weights (ours or MinkowskiEngine's) and install them.

    The file must load as an FCGF or DGR model (through the converter for MinkowskiEngine
    checkpoints); with ``sha256`` its digest must match, with ``profile`` its architecture
    must be that profile's (:func:`mbesreg.zoo.check_profile`). It is then copied unchanged.
    """
    import shutil

    from .learned.weights import load_model

    model = load_model(weights_path, "cpu", sha256=sha256)
    if profile:
        from .zoo import check_profile

        check_profile(model, profile, weights_path)
    with atomic_file(checkpoint_path) as tmp:
        shutil.copyfile(weights_path, tmp)
