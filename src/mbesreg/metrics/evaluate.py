"""Per-pair metrics table: every metric of protocol section 5 for one pair or a whole run.

Every metric is computed for every pair, also for unsuccessful ones (scored with whatever
transform the method returned); :func:`mbesreg.metrics.aggregate.summarize` decides which
pairs count for which aggregate.

Column contract of a row (:func:`metric_columns` gives the order):

``success`` (bool), ``rre_deg``, ``rte_m``, ``recalled`` (bool, strict 5 deg / 10 m),
``consistency``, ``std_of_mean``, ``std_of_points`` (m), ``hit_by_both``, ``hit_by_one``
(fractions of all grid cells), ``predicted_overlap`` (= ``hit_by_both``),
``predicted_overlap_ratio`` (= this pair's ``hit_by_both / hit_by_one``),
``registration_mse`` (m^2), ``registration_rmse`` (m), ``ir``, ``fmr``, ``r_mse`` (deg^2),
``r_mae`` (deg), ``t_mse`` (m^2), ``t_mae`` (m), then the sweep columns ``ir_d{d:.1f}``,
``fmr_d{d:.1f}``, ``fmr_tau{tau:.2f}`` (see :mod:`mbesreg.metrics.features`).

``ir``, ``fmr`` and the sweeps are NaN when the method gave no correspondences (``corr_src`` is
None: not a feature method). ``fmr`` and the ``fmr_*`` columns are stored as float 1.0 / 0.0
(NaN where not applicable) rather than bool, so that tables of feature and non-feature methods
share one dtype and their mean is directly the FMR.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from mbesreg.geometry import from_matrix16
from mbesreg.metrics.consistency import DEFAULT_RESOLUTION_M, consistency_metrics
from mbesreg.metrics.features import feature_match_metrics, feature_sweep_columns
from mbesreg.metrics.registration import registration_mse
from mbesreg.metrics.transformation import is_recalled, transformation_errors

__all__ = ["BASE_COLUMNS", "evaluate_pair", "evaluate_predictions", "metric_columns"]

#: The per-pair columns every method has, in table order (the sweeps follow).
BASE_COLUMNS: tuple[str, ...] = (
    "success",
    "rre_deg",
    "rte_m",
    "recalled",
    "consistency",
    "std_of_mean",
    "std_of_points",
    "hit_by_both",
    "hit_by_one",
    "predicted_overlap",
    "predicted_overlap_ratio",
    "registration_mse",
    "registration_rmse",
    "ir",
    "fmr",
    "r_mse",
    "r_mae",
    "t_mse",
    "t_mae",
)


def metric_columns(feature_method: bool = True) -> list[str]:
    """Column order of a per-pair row.

    ``feature_method=True`` gives every column :func:`evaluate_pair` returns (the base columns
    then the IR/FMR sweeps); ``False`` drops the sweeps, which are all NaN for a method without
    feature correspondences (a compact view; the rows themselves always carry every column so
    that tables of different methods concatenate with one schema).
    """
    cols = list(BASE_COLUMNS)
    if feature_method:
        cols += feature_sweep_columns()
    return cols


def _is_missing(value) -> bool:
    if value is None:
        return True
    return bool(np.ndim(value) == 0 and pd.isna(value))


def evaluate_pair(
    points_src: np.ndarray,
    points_ref: np.ndarray,
    T_ref_src_gt: np.ndarray,
    T_ref_src_pred: np.ndarray,
    *,
    success: bool,
    corr_src: np.ndarray | None = None,
    corr_ref: np.ndarray | None = None,
    resolution: float = DEFAULT_RESOLUTION_M,
    distance_scale: float = 1.0,
) -> dict:
    """All per-pair metrics of one prediction (one row of the metrics table).

    Args:
        points_src, points_ref: (N, 3) and (M, 3) clouds in the pair frame (metres).
        T_ref_src_gt: ground-truth 4x4 transform.
        T_ref_src_pred: the method's 4x4 transform (identity for ``null``, the ground truth for
            ``gt``), also when the method failed.
        success: the protocol's success flag of this prediction (stored, not used).
        corr_src, corr_ref: the method's feature correspondences (index arrays), or None for a
            method without features; empty arrays mean a feature method found no match.
        resolution: consistency grid cell size in metres (2 m in the benchmark).
        distance_scale: scales the distance thresholds (recall's RTE < 10 m, IR/FMR's 2 m
            and their sweeps) for surveys at another scale; 1 for the benchmark.

    Returns:
        dict keyed by :func:`metric_columns` ``(True)``, in that order (see the module
        docstring for units and NaN conventions).
    """
    if (corr_src is None) != (corr_ref is None):
        raise ValueError("corr_src and corr_ref come together")
    src = np.asarray(points_src, dtype=np.float64)
    ref = np.asarray(points_ref, dtype=np.float64)
    T_gt = np.asarray(T_ref_src_gt, dtype=np.float64)
    T_pred = np.asarray(T_ref_src_pred, dtype=np.float64)

    terr = transformation_errors(T_pred, T_gt)
    cons = consistency_metrics(src, ref, T_pred, resolution=resolution)
    mse, _ = registration_mse(src, ref, T_gt, T_pred)

    row: dict = {
        "success": bool(success),
        "rre_deg": terr["rre_deg"],
        "rte_m": terr["rte_m"],
        "recalled": is_recalled(terr["rre_deg"], terr["rte_m"], max_rte_m=10.0 * distance_scale),
        "consistency": cons["consistency"],
        "std_of_mean": cons["std_of_mean"],
        "std_of_points": cons["std_of_points"],
        "hit_by_both": cons["hit_by_both"],
        "hit_by_one": cons["hit_by_one"],
        "predicted_overlap": cons["hit_by_both"],
        "predicted_overlap_ratio": cons["hit_ratio"],
        "registration_mse": mse,
        "registration_rmse": float(np.sqrt(mse)),
        "ir": np.nan,
        "fmr": np.nan,
        "r_mse": terr["r_mse"],
        "r_mae": terr["r_mae"],
        "t_mse": terr["t_mse"],
        "t_mae": terr["t_mae"],
    }
    sweeps = feature_sweep_columns()
    if corr_src is None:
        row.update(dict.fromkeys(sweeps, np.nan))
    else:
        fm = feature_match_metrics(
            src, ref, corr_src, corr_ref, T_gt, distance_scale=distance_scale
        )
        row["ir"] = fm["ir"]
        row["fmr"] = float(fm["fmr"])
        row.update({c: float(fm[c]) for c in sweeps})
    return row


def _corr_of(pred_row: pd.Series, name: str):
    if name not in pred_row.index:
        return None
    value = pred_row[name]
    return None if _is_missing(value) else np.asarray(value, dtype=np.int32).reshape(-1)


def evaluate_predictions(
    pairs_df: pd.DataFrame,
    clouds_src: np.ndarray | Sequence[np.ndarray],
    clouds_ref: np.ndarray | Sequence[np.ndarray],
    predictions_df: pd.DataFrame,
    resolution: float = DEFAULT_RESOLUTION_M,
    progress: bool = True,
    distance_scale: float = 1.0,
) -> pd.DataFrame:
    """Per-pair metrics of one method's predictions on a set of pairs.

    Args:
        pairs_df: one row per pair with ``pair_id`` and ``T_ref_src_gt`` (16 float64 values,
            row-major).
        clouds_src, clouds_ref: the clouds aligned with ``pairs_df``'s rows: (n_pairs, N, 3)
            arrays or sequences of (N_k, 3) arrays, pair frame, metres.
        predictions_df: ``pair_id``, ``T_ref_src_pred`` (16 floats, row-major), ``success``
            (bool) and optionally ``corr_src`` / ``corr_ref`` (int index arrays or None).
        resolution: consistency grid cell size in metres.
        progress: show a tqdm progress bar.
        distance_scale: passed to :func:`evaluate_pair`.

    Returns:
        DataFrame with one row per pair in ``pairs_df`` order: ``pair_id`` first, then
        :func:`metric_columns` ``(True)``. Predictions for pair ids not in ``pairs_df`` are
        ignored.

    Raises:
        ValueError: when a pair has no prediction, a pair id is predicted twice, or the clouds
            do not match ``pairs_df`` in number.
    """
    n = len(pairs_df)
    if len(clouds_src) != n or len(clouds_ref) != n:
        raise ValueError(
            f"{n} pairs but {len(clouds_src)} source and {len(clouds_ref)} reference clouds"
        )
    dup = predictions_df["pair_id"].duplicated()
    if dup.any():
        raise ValueError(f"pair ids predicted twice: {list(predictions_df['pair_id'][dup])[:5]}")
    preds = predictions_df.set_index("pair_id", drop=False)
    missing = ~pairs_df["pair_id"].isin(preds.index)
    if missing.any():
        raise ValueError(
            f"{int(missing.sum())} pairs have no prediction, e.g. "
            f"{list(pairs_df['pair_id'][missing])[:5]}"
        )

    rows = []
    iterator = zip(pairs_df["pair_id"], pairs_df["T_ref_src_gt"], strict=True)
    for k, (pair_id, gt16) in enumerate(
        tqdm(iterator, total=n, desc="metrics", unit="pair", disable=not progress)
    ):
        pred = preds.loc[pair_id]
        row = evaluate_pair(
            clouds_src[k],
            clouds_ref[k],
            from_matrix16(np.asarray(gt16, dtype=np.float64)),
            from_matrix16(np.asarray(pred["T_ref_src_pred"], dtype=np.float64)),
            success=bool(pred["success"]),
            corr_src=_corr_of(pred, "corr_src"),
            corr_ref=_corr_of(pred, "corr_ref"),
            resolution=resolution,
            distance_scale=distance_scale,
        )
        rows.append({"pair_id": pair_id, **row})
    columns = ["pair_id", *metric_columns(True)]
    if n == 0:
        dtypes = {c: (bool if c in ("success", "recalled") else np.float64) for c in columns}
        dtypes["pair_id"] = pairs_df["pair_id"].dtype
        return pd.DataFrame({c: pd.Series(dtype=t) for c, t in dtypes.items()})
    return pd.DataFrame(rows, columns=columns)
