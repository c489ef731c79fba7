"""HeightNet's pose parameters and their defaults (what they do:
:mod:`mbesreg.learned.heightnet.pose`).

Free of torch imports, so that the registration adapter (:mod:`mbesreg.methods.heightnet`,
whose ``DEFAULTS`` these are) checks a configuration without loading torch.
"""

from __future__ import annotations

from mbesreg.registration4dof import Ransac4DofParams

__all__ = ["POSE_DEFAULTS"]

#: Pose parameters and their defaults.
POSE_DEFAULTS: dict = {
    # descriptor matching of the occupied cells: mutual (mutual nearest neighbours), knn
    # (the feature_knn nearest reference cells of every source cell) or both (hypotheses
    # from each set, verified together)
    "matching": "mutual",
    "feature_knn": 3,
    # ransac_4dof on the matched cells' keypoints (cell centre x, y; mean z): HeightNet's
    # own tolerances for 2 m cells (wider than Ransac4DofParams' defaults, which are set for
    # point matches) and its own iteration cap; the settings not listed here take
    # Ransac4DofParams' defaults
    "inlier_distance_m": 2.0,
    "checker_horizontal_m": 2.0,
    "checker_vertical_m": 1.0,
    "min_separation_m": 10.0,
    "inlier_cell_m": 4.0,
    "confidence": Ransac4DofParams.confidence,
    "max_iterations": 100_000,
    "min_inliers": 6,
    # hypotheses: RANSAC reruns on the matches left over by the earlier ones; the one whose
    # moved source cells agree best in height with the reference map (cells within
    # verify_agree_m minus cells beyond verify_disagree_m) is kept; the first scoring
    # confident_score or more ends the search (null: all n_hypotheses are drawn)
    "n_hypotheses": 6,
    "verify_agree_m": 0.5,
    "verify_disagree_m": 1.5,
    "confident_score": 450,
    # fine stage: gicp_small from the coarse estimate (first fine_wide_iterations at
    # fine_wide_distance_m, then up to fine_max_iterations at 1.5 m), or none; a fine step larger
    # than fine_max_shift_m / fine_max_rotation_deg is rejected (the coarse estimate kept)
    "fine": "gicp_small",
    "fine_wide_distance_m": 4.0,
    "fine_wide_iterations": 50,
    "fine_max_iterations": 100,
    "fine_max_shift_m": 10.0,
    "fine_max_rotation_deg": 5.0,
    # the navigation prior: gicp_small also registers from the identity (up to
    # prior_max_iterations), and whichever final estimate agrees better with the reference
    # heights is kept; none: the descriptors' estimate alone. The prior is not run where the
    # descriptors' estimate scores confident_score or more (null: on every pair)
    "prior": "gicp_small",
    "prior_max_iterations": 300,
}
