"""The adapter interface every registration method implements (protocol section 4).

This is a public API, version :data:`API_VERSION`; an external adapter may declare the
version it is written for as ``MBESREG_API = 1`` (checked when the workflow is parsed). An
adapter is a module (ours under :mod:`mbesreg.methods`, or any importable module: see
:mod:`mbesreg.methods` for how the config names it) with::

    def register(points_src, points_ref, params, *, threads=1, context=None) -> MethodResult

``points_src`` and ``points_ref`` are (N, 3) float32 arrays in the pair frame (metres); the
returned ``T_ref_src_pred`` maps source points onto the reference. Every adapter starts
from identity and sees only the two clouds, its parameters and the thread count; the
``context`` (:class:`MethodContext`) carries what a few adapters legitimately need besides
(the ground truth for the ``gt`` baseline only, a loaded model for learned methods, a
per-pair seed). ``module:function`` in the config calls another function of the same
signature.

Optional module attributes:

* ``DEFAULTS``: a dict of every parameter and its default; the config's ``params`` override
  it and unknown keys are an error (a function named by ``module:function`` may carry its
  own ``DEFAULTS`` attribute).
* ``check_params(params)``: raise ``ValueError`` to reject resolved parameters; called when
  the workflow is parsed.
* ``FEATURE_BASED = True``: ``register`` returns feature correspondences (``corr_src`` /
  ``corr_ref``) or per-point ``features_src`` / ``features_ref``; IR and FMR are scored.
  A ``features(points, params, context) -> (N, D)`` function is used for the example
  figure's t-SNE panel.
* ``BASELINE = True``: success is true by definition (as for ``null``).
* ``LEARNED = True`` with ``load_model(params, device)``: called once per worker process
  (``device`` is ``benchmark.device``); its value reaches ``register`` as
  ``context.model``. Our training rules train only the built-in learned methods.

The built-in feature adapters of one trained model (``fcgf``, ``predator``, ``bathynn``)
also have ``describe(points_src, points_ref, params, *, threads=1, context=None)``: the
pair's descriptors as a dict of arrays (``DESCRIPTOR_ARRAYS``: name -> dtype), which
depend only on the model, the two clouds, the parameters named by ``DESCRIPTOR_PARAMS``
and ``context.descriptor_seed``. The workflow computes them once per pair and model
(:mod:`mbesreg.descriptors`) and hands them to ``register`` as
``context.stored["descriptors"]`` (``{"arrays": ..., "seconds": ...}``); ``register``
then estimates the pose from them instead of running the network.

Each pair runs in a worker process with the pair timeout of the config; an exception
becomes a failed row with its message, and the run goes on. ``success`` is not decided by
the adapter: the runner applies the protocol's rule (a returned transform equal to
identity, by ``numpy.allclose``, is a failure; baselines always succeed) and keeps the
adapter's own signal in ``status``. Runtime is timed around ``register`` only, plus the
recorded runtime of the stored results it used (descriptors, a stored stage); mutual
nearest neighbours of returned features are computed outside the timed call.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["API_VERSION", "MethodContext", "MethodResult", "pair_seed", "protocol_success"]

#: Version of the adapter interface described above (an integer; a change that breaks
#: existing adapters raises it).
API_VERSION = 1


def pair_seed(pair_id: str, method: str) -> int:
    """A stable per-(pair, method) seed for methods that draw random numbers (the
    ``seed`` of :class:`MethodContext`)."""
    return zlib.crc32(f"{method}:{pair_id}".encode())


@dataclass
class MethodContext:
    """Extra inputs of an adapter call.

    ``T_ref_src_gt`` is set only for adapters registered with ``needs_gt`` (the ``gt``
    baseline). ``model`` holds a loaded model object for learned methods (see
    :mod:`mbesreg.learned`), ``seed`` a per-pair seed for methods that draw random numbers.
    ``stored`` holds results for this pair that the workflow already has, by role
    (``two_stage``: ``{"coarse": <the coarse method's prediction row>}``; an adapter with
    ``describe``: ``{"descriptors": {"arrays": <describe's dict>, "seconds": <their
    recorded computing time>}}``). ``descriptor_seed`` seeds ``describe`` (the same for
    every method of one model on a pair, so that they can share the descriptors; None:
    ``seed``).
    """

    T_ref_src_gt: np.ndarray | None = None
    model: Any = None
    seed: int = 0
    pair_id: str = ""
    stored: dict | None = None
    descriptor_seed: int | None = None


@dataclass
class MethodResult:
    """What an adapter returns for one pair.

    Attributes:
        T_ref_src_pred: 4x4 float64, maps source points into the reference frame.
        status: the method's own outcome: ``"ok"``, ``"no_convergence"``,
            ``"no_correspondences"``, ... (the runner adds ``"error: ..."``, ``"timeout"``).
        iterations, fitness, inlier_rmse: as the library reports them (None if it does not).
        corr_src, corr_ref: for feature-based methods, the mutual-nearest-neighbour feature
            correspondences as int32 index arrays into the two clouds (for IR/FMR).
        features_src, features_ref: instead of ``corr_*``, a feature method may return its
            per-point descriptors (N, D); the runner then computes the mutual nearest
            neighbours itself, outside the timed registration call, and drops the features.
        diagnostics: anything else worth keeping (JSON-serialisable values).
        runtime_extra_s: seconds of registration spent on this result outside the call (a
            stored stage's recorded runtime); the runner adds them to the row's runtime.
    """

    T_ref_src_pred: np.ndarray
    status: str = "ok"
    iterations: int | None = None
    fitness: float | None = None
    inlier_rmse: float | None = None
    corr_src: np.ndarray | None = None
    corr_ref: np.ndarray | None = None
    features_src: np.ndarray | None = None
    features_ref: np.ndarray | None = None
    diagnostics: dict = field(default_factory=dict)
    runtime_extra_s: float = 0.0

    def __post_init__(self):
        T = np.asarray(self.T_ref_src_pred, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"T_ref_src_pred must be 4x4, got {T.shape}")
        self.T_ref_src_pred = T
        if (self.corr_src is None) != (self.corr_ref is None):
            raise ValueError("corr_src and corr_ref come together")
        if self.corr_src is not None:
            self.corr_src = np.asarray(self.corr_src, dtype=np.int32).reshape(-1)
            self.corr_ref = np.asarray(self.corr_ref, dtype=np.int32).reshape(-1)
            if self.corr_src.shape != self.corr_ref.shape:
                raise ValueError("corr_src and corr_ref must have the same length")
        if (self.features_src is None) != (self.features_ref is None):
            raise ValueError("features_src and features_ref come together")

    def with_correspondences(self) -> MethodResult:
        """Fill ``corr_*`` from the features (mutual nearest neighbours) and drop them."""
        if self.corr_src is None and self.features_src is not None:
            from ..metrics import mutual_nearest_neighbours

            self.corr_src, self.corr_ref = mutual_nearest_neighbours(
                np.asarray(self.features_src), np.asarray(self.features_ref)
            )
        self.features_src = None
        self.features_ref = None
        return self


def with_defaults(method: str, defaults: dict, params: dict | None) -> dict:
    """``defaults`` updated with ``params``; unknown keys raise ``ValueError`` naming
    ``method`` (the check of an adapter called directly, without the runner's
    :func:`mbesreg.methods.resolve_params`)."""
    p = {**defaults, **(params or {})}
    unknown = sorted(set(p) - set(defaults))
    if unknown:
        raise ValueError(f"unknown {method} parameters: {unknown}")
    return p


def protocol_success(T_ref_src_pred: np.ndarray, *, baseline: bool = False) -> bool:
    """The paper's success rule: a returned transform other than identity (``allclose``).

    Open3D returns the initial identity when it finds nothing, so the authors counted
    identity as a failure. Baselines (``null``, ``gt``) always succeed by definition: their
    metrics are computed over all pairs, as in the authors' ``null``/``gt`` evaluation.
    """
    if baseline:
        return True
    T = np.asarray(T_ref_src_pred, dtype=np.float64)
    return bool(np.all(np.isfinite(T))) and not np.allclose(T, np.eye(4))
