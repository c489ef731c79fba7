"""``adapter: external``: a method whose predictions were made elsewhere.

Nothing is registered here: the workflow reads the method's predictions from
``methods.<name>.predictions``, a path pattern over ``{split}`` and ``{overlap}`` (the
values of the result paths: ``test``, ``0.6``), one file per evaluated (split, level), in
one of the formats of :mod:`mbesreg.evaluate` (parquet in our predictions schema with at
least ``pair_id`` and ``T_ref_src_pred``, CSV with ``pair_id`` and ``t00`` .. ``t33``, or
npz with the arrays ``pair_id`` and ``T_ref_src_pred``).
Each file is checked against its pairs and converted to our predictions file
(:func:`mbesreg.pipeline.import_method_predictions`, the ``import_predictions`` rule); its
sha256 is a parameter of that job, so a changed file reruns that method's import, metrics,
tables and figures.
"""

from __future__ import annotations

__all__ = ["DEFAULTS", "register"]

#: An external method takes no parameters.
DEFAULTS: dict = {}


def register(points_src, points_ref, params, *, threads=1, context=None):
    """Not callable: external predictions are read, not computed."""
    raise RuntimeError(
        "adapter 'external' registers nothing: its predictions come from the files named by "
        "methods.<name>.predictions"
    )
