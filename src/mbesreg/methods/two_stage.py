"""Two-stage registration: any method as the coarse stage, any as the fine stage.

``params: {coarse: fpfh_4dof, fine: gicp_small}``. In the workflow's config each stage names
a method configured in ``methods:`` (its params, weights and profile apply; a learned
stage's checkpoint becomes an input of this method's prediction jobs) or, failing that, an
adapter name, whose parameters ``coarse_params`` / ``fine_params`` override its defaults
(those keys are only for adapter names). :func:`mbesreg.config.method_params` turns each
stage into a *stage spec* ``{method, adapter, params, model}`` (resolved parameters; the
checkpoint file of a learned stage, else null), which is what this adapter receives; called
directly, a stage may be an adapter name or such a dict.

Per pair: the coarse stage registers the clouds from identity (as every adapter does); the
source is then moved by its estimate ``T_coarse`` and the fine stage registers it from
identity, so ``T_ref_src = T_fine @ T_coarse``. A stage that returns a non-finite matrix
counts as identity.

* Coarse failure: an exception in the coarse stage, or an estimate that fails the
  protocol's rule (identity or non-finite). ``on_coarse_failure: fine_from_identity`` (the
  default) runs the fine stage from identity (the result is the fine stage alone), with
  status ``coarse_failed: <coarse status>; fine: <fine status>``; ``fail`` skips the fine
  stage and returns identity (the pair fails), status ``coarse_failed: <coarse status>``.
* Fine failure: an exception in the fine stage keeps ``T_coarse``, status
  ``fine_failed: <message>``. A fine stage returning identity keeps ``T_coarse`` too (for a
  local method that means "no change"); its status is the status of the pair.
* Otherwise the status is the fine stage's. ``success`` is the runner's protocol rule on
  the final transform. An exception's status reads ``error: ...`` only inside a stage's
  diagnostics, so the pair is not counted among the runner's errors.
* Correspondences: the coarse stage's (``corr_*`` or ``features_*``: indices into the
  input clouds, which the fine stage does not reorder), so IR/FMR score a feature-based
  coarse stage; the fine stage's are dropped. ``iterations``, ``fitness``, ``inlier_rmse``
  are the fine stage's (the final alignment), or the coarse one's if the fine did not run.
* Runtime: the runner times the whole call (both stages); ``diagnostics`` holds each
  stage's ``{method, adapter, status, success, runtime_s, iterations, fitness,
  inlier_rmse, diagnostics}`` under ``coarse`` / ``fine``, plus ``T_coarse`` (16 values,
  row-major) and ``coarse_failed``.
* Models: :func:`load_model` gives each stage's model, loaded once per worker at the
  stage's first run (a learned stage from its spec's ``model`` file), as
  ``{"coarse": ..., "fine": ...}``, which reaches
  :func:`register` as ``context.model``. Seeds: a stage naming a configured method gets
  the per-pair seed that method gets on its own (``pair_seed(pair_id, method)``), so the
  coarse stage reproduces that method's own prediction; otherwise ``context.seed``. A
  stage's descriptor seed is the runner's, ``pair_seed(pair_id, adapter)``
  (:mod:`mbesreg.descriptors`); its descriptors are computed inline.

* Stored coarse stage (``reuse_coarse: true``, the default): in the workflow, when
  ``coarse`` names a configured method, that method's own predictions are an input of
  this method's prediction jobs and each pair's row reaches :func:`register` as
  ``context.stored["coarse"]``; it stands in for running the coarse stage again (the same
  method, parameters and per-pair seed give the same result for deterministic methods)
  and its recorded runtime is added to the pair's (``runtime_extra_s``); the coarse
  summary then says ``"stored": true``. ``reuse_coarse: false`` runs it inline.

A stage may not be ``two_stage`` itself, ``gt`` (it needs the ground truth) or
``external``; :func:`check_params` rejects those and bad stage parameters.
"""

from __future__ import annotations

import time

import numpy as np

from .base import MethodContext, MethodResult, pair_seed, protocol_success, with_defaults

__all__ = ["DEFAULTS", "STAGES", "check_params", "load_model", "register", "stage_spec"]

DEFAULTS = {
    "coarse": None,
    "fine": None,
    "coarse_params": {},
    "fine_params": {},
    "on_coarse_failure": "fine_from_identity",
    "reuse_coarse": True,
}

STAGES = ("coarse", "fine")
ON_COARSE_FAILURE = ("fine_from_identity", "fail")


def stage_spec(params: dict, stage: str) -> dict:
    """``{method, adapter, params (resolved), model}`` of one stage of resolved ``params``.

    ``params[stage]`` is an adapter name or a dict with ``adapter`` and optionally
    ``params``, ``method``, ``model``; ``params[stage + "_params"]`` overrides on top.
    Raises ``ValueError`` naming the stage.
    """
    from . import AdapterError, adapter_info, resolve_params

    value = params.get(stage)
    if isinstance(value, str):
        value = {"adapter": value}
    if not isinstance(value, dict) or not isinstance(value.get("adapter"), str):
        raise ValueError(
            f"two_stage {stage}: needs a method or adapter name (or a dict with 'adapter'), "
            f"got {value!r}"
        )
    extra = sorted(set(value) - {"adapter", "params", "method", "model"})
    if extra:
        raise ValueError(f"two_stage {stage}: unknown stage key(s) {', '.join(extra)}")
    adapter = value["adapter"]
    try:
        info = adapter_info(adapter)
    except AdapterError as e:
        raise ValueError(f"two_stage {stage}: {e}") from e
    if adapter == "two_stage" or info.module == __name__:
        raise ValueError(f"two_stage {stage}: a stage cannot be two_stage itself")
    if info.needs_gt or info.external:
        raise ValueError(f"two_stage {stage}: adapter {adapter!r} cannot be a stage")
    overrides = {**(value.get("params") or {}), **(params.get(f"{stage}_params") or {})}
    try:
        resolved = resolve_params(adapter, overrides)
    except ValueError as e:
        raise ValueError(f"two_stage {stage}: {e}") from e
    return {
        "method": value.get("method"),
        "adapter": adapter,
        "params": resolved,
        "model": value.get("model"),
    }


def check_params(params: dict) -> None:
    """Parse-time check of resolved parameters (``ValueError`` naming the problem)."""
    from . import adapter_info, check_adapter_params

    if params.get("on_coarse_failure") not in ON_COARSE_FAILURE:
        raise ValueError(
            f"two_stage on_coarse_failure: {params.get('on_coarse_failure')!r} is not one of "
            f"{', '.join(ON_COARSE_FAILURE)}"
        )
    for stage in STAGES:
        spec = stage_spec(params, stage)
        try:
            check_adapter_params(spec["adapter"], spec["params"])
        except ValueError as e:
            raise ValueError(f"two_stage {stage}: {e}") from e
        info = adapter_info(spec["adapter"])
        if info.learned and not spec["model"]:
            raise ValueError(
                f"two_stage {stage}: learned adapter {spec['adapter']!r} needs a model: name a "
                "configured method (its weights or training give the checkpoint)"
            )


class _Lazy:
    """A stage's model, loaded at its first use (a stored coarse stage never needs it)."""

    def __init__(self, load, *args):
        self._load, self._args, self._model, self._loaded = load, args, None, False

    def get(self):
        if not self._loaded:
            self._model, self._loaded = self._load(*self._args), True
        return self._model


def load_model(params: dict, device: str = "auto") -> dict:
    """``{"coarse": model, "fine": model}`` (None for a stage without a model); a model is
    loaded when its stage first runs (files are checked now)."""
    from pathlib import Path

    from . import adapter_info, get_adapter

    out = {}
    for stage in STAGES:
        spec = stage_spec(params, stage)
        info = adapter_info(spec["adapter"])
        mod = get_adapter(spec["adapter"])
        if info.learned:
            if not spec["model"]:
                raise ValueError(f"two_stage {stage}: {spec['adapter']} needs a model file")
            if not Path(spec["model"]).is_file():
                raise FileNotFoundError(f"two_stage {stage}: no model file {spec['model']}")
            out[stage] = _Lazy(mod.load_model, spec["model"], spec["params"], device)
        elif info.loads_model:
            out[stage] = _Lazy(mod.load_model, spec["params"], device)
        else:
            out[stage] = None
    return out


def _summary(spec: dict, res: MethodResult | None, seconds: float, error: str | None) -> dict:
    out = {"method": spec["method"], "adapter": spec["adapter"], "runtime_s": round(seconds, 6)}
    if res is None:
        return {**out, "status": f"error: {error}", "success": False}
    return {
        **out,
        "status": res.status,
        "success": protocol_success(res.T_ref_src_pred),
        "iterations": res.iterations,
        "fitness": res.fitness,
        "inlier_rmse": res.inlier_rmse,
        "diagnostics": res.diagnostics,
    }


def _run_stage(spec, src, ref, threads, context, model):
    """``(result or None, seconds, error message or None)`` of one stage."""
    from . import get_adapter

    seed = context.seed if context is not None else 0
    pair_id = context.pair_id if context is not None else ""
    descriptor_seed = None
    if pair_id:  # the seeds the configured method gets on its own (descriptors: per adapter)
        descriptor_seed = pair_seed(pair_id, spec["adapter"])
        if spec["method"]:
            seed = pair_seed(pair_id, spec["method"])
    t0 = time.perf_counter()
    try:
        if isinstance(model, _Lazy):
            model = model.get()
        ctx = MethodContext(model=model, seed=seed, pair_id=pair_id,
                            descriptor_seed=descriptor_seed)  # fmt: skip
        fn = get_adapter(spec["adapter"]).register
        res = fn(src, ref, spec["params"], threads=threads, context=ctx)
        if not np.all(np.isfinite(res.T_ref_src_pred)):
            res.status = f"{res.status} (non-finite transform)"
            res.T_ref_src_pred = np.eye(4)
        return res, time.perf_counter() - t0, None
    except Exception as e:  # a stage's failure is part of the pair's result
        return None, time.perf_counter() - t0, f"{type(e).__name__}: {e}"


def register(points_src, points_ref, params, *, threads=1, context=None) -> MethodResult:
    """Coarse stage from identity, fine stage from its estimate (module docstring)."""
    p = with_defaults("two_stage", DEFAULTS, params)
    coarse, fine = stage_spec(p, "coarse"), stage_spec(p, "fine")
    models = context.model if context is not None and isinstance(context.model, dict) else {}
    stored = (context.stored or {}).get("coarse") if context is not None else None
    if stored is not None:
        c_res, c_s, c_err = _stored_result(stored, coarse), float(stored["runtime_s"] or 0), None
    else:
        c_res, c_s, c_err = _run_stage(coarse, points_src, points_ref, threads, context,
                                       models.get("coarse"))  # fmt: skip
    diag = {"coarse": _summary(coarse, c_res, c_s, c_err)}
    if stored is not None:
        diag["coarse"]["stored"] = True
    c_ok = c_res is not None and protocol_success(c_res.T_ref_src_pred)
    T_c = c_res.T_ref_src_pred if c_ok else np.eye(4)
    diag.update({"coarse_failed": not c_ok, "T_coarse": T_c.reshape(16).tolist()})
    corr = {}
    if c_res is not None:
        for k in ("corr_src", "corr_ref", "features_src", "features_ref"):
            corr[k] = getattr(c_res, k)
    c_status = diag["coarse"]["status"]
    if not c_ok and p["on_coarse_failure"] == "fail":
        return MethodResult(np.eye(4), status=f"coarse_failed: {c_status}", diagnostics=diag,
                            **corr)  # fmt: skip
    src = np.asarray(points_src)
    moved = (src @ T_c[:3, :3].T + T_c[:3, 3]).astype(src.dtype, copy=False)
    f_res, f_s, f_err = _run_stage(fine, moved, points_ref, threads, context, models.get("fine"))
    diag["fine"] = _summary(fine, f_res, f_s, f_err)
    last = f_res if f_res is not None else c_res
    if f_res is None:
        T, status = T_c, f"fine_failed: {f_err}"
    else:
        T, status = f_res.T_ref_src_pred @ T_c, f_res.status
    if not c_ok:
        status = f"coarse_failed: {c_status}; fine: {diag['fine']['status']}"
    return MethodResult(
        T_ref_src_pred=T,
        status=status,
        iterations=last.iterations if last is not None else None,
        fitness=last.fitness if last is not None else None,
        inlier_rmse=last.inlier_rmse if last is not None else None,
        diagnostics=diag,
        runtime_extra_s=c_s if stored is not None else 0.0,
        **corr,
    )


def _stored_result(row: dict, spec: dict) -> MethodResult:
    """The coarse stage's :class:`MethodResult` from its method's stored prediction row
    (:func:`mbesreg.predict.stored_rows`); ``ValueError`` if the row is another method's."""
    import json

    if spec["method"] and row.get("method") != spec["method"]:
        raise ValueError(
            f"stored coarse prediction of pair {row.get('pair_id')!r} is method "
            f"{row.get('method')!r}'s, not {spec['method']!r}'s"
        )
    T = np.asarray(row["T_ref_src_pred"], dtype=np.float64).reshape(4, 4)
    has_corr = row.get("corr_src") is not None
    return MethodResult(
        T_ref_src_pred=T,
        status=str(row["status"]),
        iterations=row.get("iterations"),
        fitness=row.get("fitness"),
        inlier_rmse=row.get("inlier_rmse"),
        corr_src=np.asarray(row["corr_src"], dtype=np.int32) if has_corr else None,
        corr_ref=np.asarray(row["corr_ref"], dtype=np.int32) if has_corr else None,
        diagnostics=json.loads(row.get("diagnostics") or "{}"),
    )
