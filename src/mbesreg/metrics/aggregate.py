"""Aggregation of per-pair metrics (protocol section 5 "Aggregation", reference notes 4.3, 4.6).

:func:`summarize` reduces the per-pair rows of one (method, split, overlap level) group to one
dict; :func:`summarize_groups` applies it per group. Every pair has equal weight (means of
per-pair values, never pooled over grid cells), as in the authors' ``summarize_metrics``.

Which pairs count (the authors evaluated ``pred`` rows only on successful pairs):

* over **all** pairs: ``n_pairs``, ``success_rate``, ``recall_all`` (a failure counts as a
  miss), and the feature metrics ``fmr``, ``ir`` and their sweeps (FMR does not depend on the
  transform; a pair of a feature method without correspondences counts as IR 0 / no match);
* over the **successful** pairs: ``consistency``, ``std_of_mean``, ``std_of_points``,
  ``predicted_overlap`` (mean ``hit_by_both``), ``hit_by_one``, ``predicted_overlap_ratio``,
  ``recall`` (the authors' number: recalled / successful), the recall sweeps,
  ``registration_rmse``, ``r_mae``, ``t_mae``, ``r_rmse``, ``t_rmse``;
* over the **recalled successful** pairs: ``rre_deg_mean``, ``rre_deg_rmse``, ``rte_m_mean``,
  ``rte_m_rmse`` (what the paper's "RRE/RTE of correctly recalled pairs" shows).

An aggregate over an empty set of pairs is NaN. Deviation from the authors: they applied
``nan_to_num``, so the RRE/RTE of a group without recalled pairs read 0; NaN here says "no
pair" instead of pretending a perfect error. Means use plain ``mean`` (no ``nanmean``): a
NaN in a counted pair (a successful prediction with a non-finite transform) shows up as NaN
instead of being silently dropped.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from mbesreg.metrics.features import feature_sweep_columns

__all__ = [
    "RECALL_RRE_THRESHOLDS_DEG",
    "RECALL_RTE_THRESHOLDS_M",
    "summarize",
    "summarize_groups",
    "summary_columns",
]

#: Translation thresholds of the recall sweep (rotation unbounded): 0 .. 19 m.
RECALL_RTE_THRESHOLDS_M: tuple[int, ...] = tuple(range(20))
#: Rotation thresholds of the recall sweep (translation unbounded): 0 .. 9 degrees.
RECALL_RRE_THRESHOLDS_DEG: tuple[int, ...] = tuple(range(10))

_GROUP_KEYS = ("method", "split", "level")


def _mean(values: pd.Series | np.ndarray) -> float:
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()) if len(a) else float("nan")


def _sqrt_mean(values: pd.Series | np.ndarray) -> float:
    return float(np.sqrt(_mean(values)))


def summary_columns() -> list[str]:
    """Keys of :func:`summarize`'s dict, in table order."""
    return [
        "n_pairs",
        "n_success",
        "n_recalled",
        "success_rate",
        "consistency",
        "std_of_mean",
        "std_of_points",
        "predicted_overlap",
        "hit_by_one",
        "predicted_overlap_ratio",
        "recall",
        "recall_all",
        "rre_deg_mean",
        "rre_deg_rmse",
        "rte_m_mean",
        "rte_m_rmse",
        "registration_rmse",
        "r_mae",
        "r_rmse",
        "t_mae",
        "t_rmse",
        "fmr",
        "ir",
        *feature_sweep_columns(),
        *(f"recall_rte{k}" for k in RECALL_RTE_THRESHOLDS_M),
        *(f"recall_rre{k}" for k in RECALL_RRE_THRESHOLDS_DEG),
    ]


def _feature_mean(values: pd.Series) -> float:
    """Mean over all pairs; NaN if no pair has the metric, else a missing pair counts as 0."""
    a = np.asarray(values, dtype=np.float64)
    if len(a) == 0 or np.isnan(a).all():
        return float("nan")
    return float(np.nan_to_num(a, nan=0.0).mean())


def summarize(metrics_df: pd.DataFrame) -> dict:
    """Aggregates of one group's per-pair rows (one method, split and overlap level).

    Args:
        metrics_df: rows of :func:`mbesreg.metrics.evaluate_predictions` (columns of
            :func:`mbesreg.metrics.metric_columns`); extra columns are ignored.

    Returns:
        dict keyed by :func:`summary_columns` (see the module docstring for which pairs each
        aggregate covers):

        * ``n_pairs``, ``n_success``, ``n_recalled`` (recalled and successful): ints;
        * ``success_rate``: successful / all pairs;
        * ``consistency``, ``std_of_mean``, ``std_of_points`` (m), ``predicted_overlap``
          (mean ``hit_by_both``), ``hit_by_one``: means over successful pairs;
        * ``predicted_overlap_ratio``: ``mean(hit_by_both) / mean(hit_by_one)`` over the
          successful pairs, a ratio of means as the authors' log prints it (NaN if the mean
          ``hit_by_one`` is 0);
        * ``recall``: recalled / successful pairs (the authors' number); ``recall_all``:
          recalled-and-successful / all pairs;
        * ``rre_deg_mean``, ``rre_deg_rmse`` (deg), ``rte_m_mean``, ``rte_m_rmse`` (m): mean and
          root-mean-square over the recalled successful pairs (NaN if none; the authors'
          ``nan_to_num`` gave 0);
        * ``registration_rmse`` (m): ``sqrt(mean registration_mse)`` over successful pairs;
        * ``r_mae`` (deg), ``t_mae`` (m): means; ``r_rmse`` (deg), ``t_rmse`` (m):
          ``sqrt(mean r_mse)``, ``sqrt(mean t_mse)``, over successful pairs;
        * ``fmr``, ``ir`` and every ``ir_d*`` / ``fmr_d*`` / ``fmr_tau*`` sweep column: means
          over all pairs (NaN if no pair of the group has correspondences);
        * ``recall_rte{k}``: fraction of successful pairs with ``rte_m < k`` (rotation
          unbounded), k = 0..19 m; ``recall_rre{k}``: with ``rre_deg < k`` (translation
          unbounded), k = 0..9 deg (strict, as the authors' sweep).
    """
    df = metrics_df
    success = np.asarray(df["success"], dtype=bool)
    recalled = np.asarray(df["recalled"], dtype=bool)
    ok = df[success]
    hit = df[success & recalled]
    n_pairs = len(df)
    n_success = len(ok)

    mean_both = _mean(ok["hit_by_both"])
    mean_one = _mean(ok["hit_by_one"])
    out: dict = {
        "n_pairs": n_pairs,
        "n_success": n_success,
        "n_recalled": len(hit),
        "success_rate": n_success / n_pairs if n_pairs else float("nan"),
        "consistency": _mean(ok["consistency"]),
        "std_of_mean": _mean(ok["std_of_mean"]),
        "std_of_points": _mean(ok["std_of_points"]),
        "predicted_overlap": mean_both,
        "hit_by_one": mean_one,
        "predicted_overlap_ratio": mean_both / mean_one if mean_one > 0 else float("nan"),
        "recall": len(hit) / n_success if n_success else float("nan"),
        "recall_all": len(hit) / n_pairs if n_pairs else float("nan"),
        "rre_deg_mean": _mean(hit["rre_deg"]),
        "rre_deg_rmse": _sqrt_mean(np.asarray(hit["rre_deg"], dtype=np.float64) ** 2),
        "rte_m_mean": _mean(hit["rte_m"]),
        "rte_m_rmse": _sqrt_mean(np.asarray(hit["rte_m"], dtype=np.float64) ** 2),
        "registration_rmse": _sqrt_mean(ok["registration_mse"]),
        "r_mae": _mean(ok["r_mae"]),
        "r_rmse": _sqrt_mean(ok["r_mse"]),
        "t_mae": _mean(ok["t_mae"]),
        "t_rmse": _sqrt_mean(ok["t_mse"]),
    }
    for col in ["fmr", "ir", *feature_sweep_columns()]:
        out[col] = _feature_mean(df[col]) if col in df.columns else float("nan")
    rte_ok = np.asarray(ok["rte_m"], dtype=np.float64)
    rre_ok = np.asarray(ok["rre_deg"], dtype=np.float64)
    for k in RECALL_RTE_THRESHOLDS_M:
        out[f"recall_rte{k}"] = _mean(rte_ok < k)
    for k in RECALL_RRE_THRESHOLDS_DEG:
        out[f"recall_rre{k}"] = _mean(rre_ok < k)
    return out


def summarize_groups(metrics_df: pd.DataFrame, by: Sequence[str] = _GROUP_KEYS) -> pd.DataFrame:
    """:func:`summarize` per group (default: per method, split and level), one row each.

    Group keys missing from ``metrics_df`` are skipped (e.g. a table of one method without a
    ``method`` column). Returns the group keys followed by :func:`summary_columns`.
    """
    keys = [k for k in by if k in metrics_df.columns]
    if not keys:
        return pd.DataFrame([summarize(metrics_df)], columns=summary_columns())
    rows = []
    for values, group in metrics_df.groupby(keys, sort=True, dropna=False):
        rows.append({**dict(zip(keys, values, strict=True)), **summarize(group)})
    return pd.DataFrame(rows, columns=[*keys, *summary_columns()])
