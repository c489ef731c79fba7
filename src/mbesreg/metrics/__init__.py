"""Registration metrics of the benchmark (protocol section 5, reference notes section 4).

Per pair (all in the pair frame, metres and degrees):

* :func:`transformation_errors`, :func:`is_recalled`: RRE, RTE, DCP-style Euler / translation
  MSE and MAE; registration recall with strict 5 deg / 10 m thresholds.
* :func:`consistency_metrics`: the authors' grid consistency error, z spreads and hit
  fractions (predicted overlap), exact and vectorised.
* :func:`registration_mse`: mean squared residual on ground-truth mutual nearest neighbours.
* :func:`mutual_nearest_neighbours`, :func:`feature_match_metrics`: feature correspondences
  and their inlier ratio / feature match recall, with the threshold sweeps.
* :func:`evaluate_pair`, :func:`evaluate_predictions`: one row / one table of all of them.

Per (method, split, level): :func:`summarize`, :func:`summarize_groups`.
"""

from mbesreg.metrics.aggregate import (
    RECALL_RRE_THRESHOLDS_DEG,
    RECALL_RTE_THRESHOLDS_M,
    summarize,
    summarize_groups,
    summary_columns,
)
from mbesreg.metrics.consistency import DEFAULT_RESOLUTION_M, consistency_metrics
from mbesreg.metrics.evaluate import (
    BASE_COLUMNS,
    evaluate_pair,
    evaluate_predictions,
    metric_columns,
)
from mbesreg.metrics.features import (
    FMR_DISTANCE_M,
    FMR_RATIO,
    FMR_RATIOS,
    IR_DISTANCES_M,
    correspondence_distances,
    feature_match_metrics,
    feature_sweep_columns,
    fmr_distance_column,
    fmr_ratio_column,
    ir_distance_column,
    mutual_nearest_neighbours,
)
from mbesreg.metrics.registration import gt_mutual_nearest_neighbours, registration_mse
from mbesreg.metrics.transformation import (
    DEFAULT_MAX_RRE_DEG,
    DEFAULT_MAX_RTE_M,
    is_recalled,
    relative_rotation_error_deg,
    transformation_errors,
)

__all__ = [
    "BASE_COLUMNS",
    "DEFAULT_MAX_RRE_DEG",
    "DEFAULT_MAX_RTE_M",
    "DEFAULT_RESOLUTION_M",
    "FMR_DISTANCE_M",
    "FMR_RATIO",
    "FMR_RATIOS",
    "IR_DISTANCES_M",
    "RECALL_RRE_THRESHOLDS_DEG",
    "RECALL_RTE_THRESHOLDS_M",
    "consistency_metrics",
    "correspondence_distances",
    "evaluate_pair",
    "evaluate_predictions",
    "feature_match_metrics",
    "feature_sweep_columns",
    "fmr_distance_column",
    "fmr_ratio_column",
    "gt_mutual_nearest_neighbours",
    "ir_distance_column",
    "is_recalled",
    "metric_columns",
    "mutual_nearest_neighbours",
    "registration_mse",
    "relative_rotation_error_deg",
    "summarize",
    "summarize_groups",
    "summary_columns",
    "transformation_errors",
]
