"""The benchmark's figures (protocol section 6), drawn with matplotlib, byte-stable on rerun.

One module per figure family; every public name is importable from here
(``from mbesreg.figures import plot_consistency``):

* :mod:`~mbesreg.figures.summary`: the summary's line figures against effective overlap,
  as small multiples by method family: :func:`plot_consistency` (consistency error,
  predicted overlap, success rate: the paper's Fig. 3), :func:`plot_transformation`
  (recall, RRE, RTE: Fig. 4), :func:`plot_correspondence` (feature match recall: Fig. 5);
* :mod:`~mbesreg.figures.heatmap`: :func:`plot_recall`, the recall of every method and
  level as a heat map per terrain, value and 95 % interval in each cell;
* :mod:`~mbesreg.figures.registrability`: :func:`plot_registrability`, each method's recall
  in quantile bins of the pairs' registrability;
* :mod:`~mbesreg.figures.example_pair`: :func:`plot_example_pair`, one pair, per method its
  prediction, consistency-error map and feature t-SNE (Fig. 1);
* :mod:`~mbesreg.figures.trajectory`: :func:`plot_trajectory`, the survey track coloured by
  depth with the test area outlined;
* :mod:`~mbesreg.figures._common`: saving (:func:`save_figure`), reading a summary, the
  method families.

The significance matrices of the paired tests are :mod:`mbesreg.significance`.

Every ``plot_*`` function is pure: it returns a :class:`matplotlib.figure.Figure` built
without pyplot (no global figure registry, no GUI backend; PNGs go through Agg). The thin
``write_*`` functions read the inputs and call :func:`save_figure`, which writes PNG and PDF
without timestamps or software versions, so a rerun gives identical bytes. Styles (colours,
markers, labels per method) come from :mod:`mbesreg.plotstyle`.
"""

from ._common import (
    FAMILIES,
    PDF_METADATA,
    PNG_METADATA,
    family_rows,
    method_family,
    save_figure,
)
from .example_pair import (
    MAX_MAP_CELLS,
    ExamplePair,
    adapter_feature_function,
    load_example_pair,
    plot_example_pair,
    position_colors,
    tsne_of_features,
    write_example_pair_figure,
)
from .heatmap import RecallMatrix, plot_recall, recall_matrices, write_recall_figure
from .registrability import (
    RegistrabilityBins,
    plot_registrability,
    read_registrability_inputs,
    recall_by_registrability,
    registrability_bins,
    write_registrability_figure,
)
from .summary import (
    plot_consistency,
    plot_correspondence,
    plot_transformation,
    write_consistency_figure,
    write_correspondence_figure,
    write_transformation_figure,
)
from .trajectory import (
    SurveyTrack,
    ping_positions,
    plot_trajectory,
    submap_track,
    survey_track,
    write_submap_trajectory_figure,
    write_trajectory_figure,
)

__all__ = [
    "FAMILIES",
    "MAX_MAP_CELLS",
    "PDF_METADATA",
    "PNG_METADATA",
    "ExamplePair",
    "RecallMatrix",
    "RegistrabilityBins",
    "SurveyTrack",
    "adapter_feature_function",
    "family_rows",
    "load_example_pair",
    "method_family",
    "ping_positions",
    "plot_consistency",
    "plot_correspondence",
    "plot_example_pair",
    "plot_recall",
    "plot_registrability",
    "plot_trajectory",
    "plot_transformation",
    "position_colors",
    "read_registrability_inputs",
    "recall_by_registrability",
    "recall_matrices",
    "registrability_bins",
    "save_figure",
    "submap_track",
    "survey_track",
    "tsne_of_features",
    "write_consistency_figure",
    "write_correspondence_figure",
    "write_example_pair_figure",
    "write_recall_figure",
    "write_registrability_figure",
    "write_submap_trajectory_figure",
    "write_trajectory_figure",
    "write_transformation_figure",
]
