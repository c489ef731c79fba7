"""Loading and checking the benchmark configuration.

The JSON schema :data:`SCHEMA_PATH` (``config.schema.yaml``, shipped in the package) defines
every key, its type, range and default (``additionalProperties: false`` everywhere, so a
misspelt key fails). The workflow validates with Snakemake's ``validate`` against the same
file (which fills the defaults); this module adds what a schema cannot say: method
parameters against each adapter's ``DEFAULTS``, cross references between keys, and the
sizes the pipeline needs. Every error names the key and the problem.
"""

from __future__ import annotations

import copy
import itertools
from pathlib import Path

import yaml

from .length_scale import PROTOCOL_LENGTHS, scale_defaults, scaled_length
from .methods import AdapterError, adapter_info, check_adapter_params, resolve_params
from .submaps import n_submaps_for

__all__ = [
    "SCHEMA_PATH",
    "ConfigError",
    "apply_length_scale",
    "check_config",
    "evaluation_splits",
    "external_methods",
    "external_prediction_files",
    "learned_methods",
    "length_scale",
    "load_config",
    "method_params",
    "model_checkpoint",
    "pair_splits",
    "stage_methods",
    "validate_schema",
]

#: The config's JSON schema (package data: also there in a non-editable install).
SCHEMA_PATH = Path(__file__).resolve().with_name("config.schema.yaml")


class ConfigError(ValueError):
    """A configuration problem; the message names the key."""


def _schema() -> dict:
    if not SCHEMA_PATH.is_file():  # pragma: no cover - a broken install
        raise FileNotFoundError(f"{SCHEMA_PATH}: the config schema is missing")
    return yaml.safe_load(SCHEMA_PATH.read_text())


def validate_schema(config: dict) -> dict:
    """Validate against the schema and fill defaults (as Snakemake's ``validate`` does)."""
    import jsonschema

    schema = _schema()
    config = copy.deepcopy(config)
    validator_cls = jsonschema.Draft202012Validator

    def set_defaults(validator, properties, instance, schema):
        if isinstance(instance, dict):
            for prop, sub in properties.items():
                if "default" in sub and prop not in instance:
                    instance[prop] = copy.deepcopy(sub["default"])
        yield from validator_cls.VALIDATORS["properties"](validator, properties, instance, schema)

    filling = jsonschema.validators.extend(validator_cls, {"properties": set_defaults})
    errors = sorted(filling(schema).iter_errors(config), key=lambda e: list(e.absolute_path))
    if errors:
        e = errors[0]
        where = ".".join(str(p) for p in e.absolute_path) or "(top level)"
        raise ConfigError(f"config key {where}: {e.message}")
    return config


def length_scale(config: dict) -> float:
    """``protocol.length_scale`` (1.0 where the config does not set it)."""
    return float((config.get("protocol") or {}).get("length_scale", 1.0))


def apply_length_scale(config: dict) -> dict:
    """Fill in the lengths that ``protocol.length_scale`` derives (:mod:`mbesreg.length_scale`),
    in place, before the schema fills its defaults; returns the config.

    At a scale ``s != 1``: each of :data:`~mbesreg.length_scale.PROTOCOL_LENGTHS` that the
    config does not give becomes the schema's default times ``s``; each method whose adapter
    is not learned gets, in its ``params``, every ``_m`` default of its adapter that they do
    not give, times ``s``; a ``two_stage`` method's stage that names an adapter (not a
    configured method) gets them in ``<stage>_params``. Given values win. At ``s == 1``, or
    with a scale that is not a positive number (the schema then reports it), nothing changes.
    Methods whose adapter cannot be loaded are left for :func:`check_config` to report.
    """
    s = (config.get("protocol") or {}).get("length_scale", 1.0)
    if isinstance(s, bool) or not isinstance(s, int | float) or s <= 0 or s == 1:
        return config
    props = _schema()["properties"]
    for section, key in PROTOCOL_LENGTHS:
        block = config.get(section)
        if block is None:
            block = config[section] = {}
        if isinstance(block, dict) and key not in block:
            default = props[section]["properties"][key]["default"]
            block[key] = scaled_length(default, s)
    from .methods import two_stage

    for spec in (config.get("methods") or {}).values():
        if not isinstance(spec, dict) or not isinstance(spec.get("adapter"), str):
            continue
        adapter = spec["adapter"]
        params = spec.get("params")
        if params is not None and not isinstance(params, dict):
            continue
        if adapter == "two_stage":
            for stage in two_stage.STAGES:
                name = (params or {}).get(stage)
                if not isinstance(name, str) or name in config["methods"]:
                    continue
                extra = _scaled_defaults(name, (params or {}).get(f"{stage}_params"), s)
                if extra:
                    params = spec["params"] = dict(params or {})
                    params[f"{stage}_params"] = {**(params.get(f"{stage}_params") or {}), **extra}
            continue
        extra = _scaled_defaults(adapter, params, s)
        if extra:
            spec["params"] = {**(params or {}), **extra}
    return config


def _scaled_defaults(adapter: str, given: dict | None, s: float) -> dict:
    """The scaled ``_m`` defaults of a classical adapter that ``given`` lacks ({} for a
    learned adapter or one that cannot be loaded)."""
    from .methods import get_adapter

    try:
        if adapter_info(adapter).learned:
            return {}
        defaults = dict(getattr(get_adapter(adapter), "DEFAULTS", None) or {})
    except (AdapterError, ValueError, ImportError):
        return {}
    return scale_defaults(defaults, given if isinstance(given, dict) else None, s)


def method_params(config: dict, method: str) -> dict:
    """The resolved parameters of one configured method (adapter defaults + overrides).

    For a ``two_stage`` method each stage becomes its stage spec (``{method, adapter,
    params, model}``, :mod:`mbesreg.methods.two_stage`): a stage naming a configured method
    takes that method's adapter, resolved parameters and, if learned, its checkpoint
    (:func:`model_checkpoint`); another name is an adapter with ``<stage>_params``.
    Raises :class:`ConfigError` naming the key.
    """
    spec = config["methods"][method]
    params = resolve_params(spec["adapter"], spec.get("params"))
    if spec["adapter"] == "two_stage":
        params = _two_stage_params(config, method, params)
    return params


def model_checkpoint(config: dict, method: str) -> str:
    """The checkpoint the workflow trains or imports for a learned method (the path of
    ``model_of`` in workflow/rules/common.smk)."""
    return f"results/{config['survey']['name']}/models/{method}/checkpoint.pt"


def stage_methods(config: dict, method: str) -> list[str]:
    """The configured methods a ``two_stage`` method's stages name (empty for others)."""
    spec = config["methods"][method]
    if spec["adapter"] != "two_stage":
        return []
    params = spec.get("params") or {}
    return [params[s] for s in ("coarse", "fine") if params.get(s) in config["methods"]]


def reused_coarse(config: dict, method: str) -> str | None:
    """The configured method whose stored predictions a ``two_stage`` method's coarse stage
    reuses (``reuse_coarse``, on by default, and ``coarse`` naming a configured method), or
    None."""
    from .methods import two_stage

    spec = config["methods"][method]
    if spec["adapter"] != "two_stage":
        return None
    params = {**two_stage.DEFAULTS, **(spec.get("params") or {})}
    name = params["coarse"]
    if params["reuse_coarse"] and isinstance(name, str) and name in config["methods"]:
        return name
    return None


def _two_stage_params(config: dict, method: str, params: dict) -> dict:
    from .methods import two_stage

    methods, out = config["methods"], dict(params)
    for stage in two_stage.STAGES:
        key = f"config key methods.{method}.params.{stage}"
        name = params.get(stage)
        if not isinstance(name, str):
            raise ConfigError(f"{key}: name a configured method or an adapter (got {name!r})")
        if name in methods:
            if params.get(f"{stage}_params"):
                raise ConfigError(
                    f"config key methods.{method}.params.{stage}_params: {stage} names the "
                    f"configured method {name!r}, whose own params apply; set them there"
                )
            s = methods[name]
            if s["adapter"] == "two_stage":
                raise ConfigError(f"{key}: {name!r} is itself a two_stage method")
            try:
                learned = adapter_info(s["adapter"]).learned
                stage_params = resolve_params(s["adapter"], s.get("params"))
            except ValueError as e:
                raise ConfigError(f"{key}: method {name!r}: {e}") from e
            out[stage] = {
                "method": name,
                "adapter": s["adapter"],
                "params": stage_params,
                "model": model_checkpoint(config, name) if learned else None,
            }
        else:
            try:
                adapter_info(name)
            except AdapterError as e:
                raise ConfigError(
                    f"{key}: {name!r} is not a configured method, nor an adapter ({e})"
                ) from e
            out[stage] = {"method": None, "adapter": name, "params": {}, "model": None}
    try:
        two_stage.check_params(out)
        for stage in two_stage.STAGES:
            out[stage] = two_stage.stage_spec(out, stage)
    except ValueError as e:
        raise ConfigError(f"config key methods.{method}.params: {e}") from e
    out["coarse_params"], out["fine_params"] = {}, {}
    return out


def learned_methods(config: dict) -> list[str]:
    """Configured methods whose adapter is a learned one."""
    return [m for m, s in config.get("methods", {}).items() if adapter_info(s["adapter"]).learned]


def external_methods(config: dict) -> list[str]:
    """Configured methods whose predictions come from files (``adapter: external``)."""
    return [m for m, s in config.get("methods", {}).items() if adapter_info(s["adapter"]).external]


def external_prediction_files(config: dict, method: str) -> dict[tuple[str, str], str]:
    """``(split, overlap) -> file`` of an external method, for every evaluated level
    (``overlap`` as in the result paths: ``0.6``)."""
    pattern = config["methods"][method]["predictions"]
    return {
        (s, f"{r:.1f}"): pattern.format(split=s, overlap=f"{r:.1f}")
        for s in evaluation_splits(config)
        for r in config["pairs"]["overlaps"]
    }


def evaluation_splits(config: dict) -> list[str]:
    return list(config["benchmark"]["splits"])


def pair_splits(config: dict) -> dict[str, list[float]]:
    """Split -> overlap levels whose pairs the workflow needs (evaluation and training)."""
    out: dict[str, set] = {}
    for s in evaluation_splits(config):
        out.setdefault(s, set()).update(config["pairs"]["overlaps"])
    trained = [m for m in learned_methods(config) if not config["methods"][m].get("weights")]
    if trained:
        out.setdefault("train", set()).update(config["training"]["overlaps"])
        out.setdefault("val", set()).update(config["training"]["validation_overlaps"])
    return {s: sorted(v) for s, v in out.items()}


def _check_type(method: str, key: str, value, default) -> None:
    if default is None or value is None:
        return
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, int | float) and not isinstance(value, bool)
    elif isinstance(default, str):
        ok = isinstance(value, str)
    elif isinstance(default, list | tuple):
        ok = isinstance(value, list | tuple)
    else:
        ok = True
    if not ok:
        raise ConfigError(
            f"config key methods.{method}.params.{key}: expected {type(default).__name__}, "
            f"got {value!r}"
        )


def _check_external(config: dict, name: str, spec: dict, external: bool) -> None:
    key = f"config key methods.{name}.predictions"
    fmt = spec.get("format", "auto")
    if not external:
        if spec.get("predictions"):
            raise ConfigError(f"{key}: only adapter external takes prediction files")
        if fmt != "auto":
            raise ConfigError(f"config key methods.{name}.format: only for adapter external")
        return
    if fmt == "authors" and config["survey"]["source"] != "dotson":
        raise ConfigError(
            f"config key methods.{name}.format: the authors' result files name DotsonEast "
            f"patches; format authors needs survey.source dotson (got "
            f"{config['survey']['source']!r})"
        )
    pattern = spec.get("predictions")
    if not pattern:
        raise ConfigError(f"{key}: adapter external needs a path pattern of its predictions")
    for field in ("{split}", "{overlap}"):
        if field not in pattern:
            raise ConfigError(f"{key}: the pattern {pattern!r} has no {field}")
    try:
        files = external_prediction_files(config, name)
    except (KeyError, IndexError, ValueError) as e:
        raise ConfigError(f"{key}: bad pattern {pattern!r} ({e})") from e
    exists = Path.exists if fmt == "authors" else Path.is_file
    missing = [f"{f} ({s}, {r})" for (s, r), f in files.items() if not exists(Path(f))]
    if missing:
        raise ConfigError(f"{key}: prediction file(s) not found: {', '.join(missing[:3])}")


def check_config(config: dict) -> dict:
    """Checks beyond the schema; returns the config. Raises :class:`ConfigError`."""
    methods = config.get("methods", {})
    if not methods:
        raise ConfigError("config key methods: no method configured")
    for name, spec in methods.items():
        adapter = spec["adapter"]
        try:
            info = adapter_info(adapter)
        except AdapterError as e:
            raise ConfigError(f"config key methods.{name}.adapter: {e}") from e
        try:
            params = resolve_params(adapter, spec.get("params"))
        except ValueError as e:
            raise ConfigError(f"config key methods.{name}.params: {e}") from e
        defaults = resolve_params(adapter, {})
        for k, v in (spec.get("params") or {}).items():
            _check_type(name, k, v, defaults[k])
        try:
            check_adapter_params(adapter, params)
        except AdapterError as e:
            raise ConfigError(f"config key methods.{name}.params: {e}") from e
        if adapter == "two_stage":
            method_params(config, name)  # the stages: ConfigError naming the key
        _check_external(config, name, spec, info.external)
        if not info.learned:
            for key in ("weights", "features_from"):
                if spec.get(key):
                    raise ConfigError(
                        f"config key methods.{name}.{key}: only learned methods take it"
                    )
            if spec.get("train"):
                raise ConfigError(f"config key methods.{name}.train: {adapter} is not trained")
        if spec.get("weights") and not Path(spec["weights"]).exists():
            raise ConfigError(f"config key methods.{name}.weights: {spec['weights']} not found")
        if spec.get("weights_sha256") and not spec.get("weights"):
            raise ConfigError(f"config key methods.{name}.weights_sha256: no weights given")
        _check_fine_tuning(name, spec, info.learned)
        if spec.get("profile") and not spec.get("weights"):
            raise ConfigError(
                f"config key methods.{name}.profile: only with weights (a trained method's "
                "profile is train.profile)"
            )
        if info.learned and not spec.get("weights"):
            from .learned.train import resolve_params as resolve_train_params

            try:
                resolve_train_params(adapter, spec.get("train"))
            except ValueError as e:
                raise ConfigError(f"config key methods.{name}.train: {e}") from e
        if adapter == "dgr" and not spec.get("weights"):
            src = spec.get("features_from")
            if not src or src not in methods or methods[src]["adapter"] != "fcgf":
                raise ConfigError(
                    f"config key methods.{name}.features_from: must name a configured fcgf "
                    f"method (got {src!r})"
                )
    _check_scaled_stages(config)
    survey = config["survey"]
    if survey["source"] != "files" and survey.get("ping_splits"):
        raise ConfigError("config key survey.ping_splits: only for survey.source files")
    if survey["source"] == "simulator":
        _check_simulator_blocks(config)
    elif survey["source"] == "dotson":
        root = survey.get("dotson_root")
        if not root or not Path(root).is_dir():
            raise ConfigError(
                f"config key survey.dotson_root: source 'dotson' needs the released "
                f"DotsonEast folder (got {root!r}, which is not a folder)"
            )
    else:
        if not survey.get("files"):
            raise ConfigError("config key survey.files: source 'files' needs raw files")
        if survey.get("ping_splits"):
            _check_ping_splits(config)
        elif not survey.get("splits"):
            raise ConfigError(
                "config key survey.splits: say which files form which split (or give "
                "survey.ping_splits)"
            )
    return config


def _check_fine_tuning(name: str, spec: dict, learned: bool) -> None:
    """``init_weights`` / ``max_minutes`` only on a learned method that is trained here (not
    DGR, whose initial weights are its FCGF's), the file present, a digest only with it."""
    for key in ("init_weights", "init_weights_sha256", "max_minutes"):
        if spec.get(key) is None:
            continue
        if not learned or spec.get("weights"):
            raise ConfigError(
                f"config key methods.{name}.{key}: only for a learned method trained in the "
                "workflow (no `weights`)"
            )
    init = spec.get("init_weights")
    if init is not None:
        if spec["adapter"] == "dgr":
            raise ConfigError(
                f"config key methods.{name}.init_weights: DGR starts from the FCGF of "
                "features_from; fine-tune that FCGF instead"
            )
        if not Path(init).is_file():
            raise ConfigError(f"config key methods.{name}.init_weights: {init} not found")
    if spec.get("init_weights_sha256") and init is None:
        raise ConfigError(f"config key methods.{name}.init_weights_sha256: no init_weights")


def _check_ping_splits(config: dict) -> None:
    """Ping ranges non-empty, each at least one submap long, and those of different splits
    at least one submap's length apart (no submap of one split overlaps another's)."""
    need = int(config["submaps"]["pings_per_submap"])
    ranges = sorted((a, b, name) for name, (a, b) in config["survey"]["ping_splits"].items())
    for a, b, name in ranges:
        if b - a < need:
            raise ConfigError(
                f"config key survey.ping_splits.{name}: [{a}, {b}) holds {b - a} pings, fewer "
                f"than one submap ({need}, submaps.pings_per_submap)"
            )
    for (_, b, first), (a, _, second) in itertools.pairwise(ranges):
        if a - b < need:
            raise ConfigError(
                f"config key survey.ping_splits.{second}: starts {a - b} pings after "
                f"{first} ends; keep splits at least one submap ({need} pings) apart"
            )


def _check_scaled_stages(config: dict) -> None:
    """At a length scale other than 1, a learned method runs only as a method of its own
    (the runner scales its clouds, and the trainer its training pairs): a ``two_stage``
    method may reuse a learned coarse method's predictions but not run a learned stage
    inline."""
    if length_scale(config) == 1.0:
        return
    from .methods import two_stage

    methods = config["methods"]
    for name, spec in methods.items():
        if spec["adapter"] != "two_stage":
            continue
        params = {**two_stage.DEFAULTS, **(spec.get("params") or {})}
        reused = reused_coarse(config, name)
        for stage in two_stage.STAGES:
            target = params.get(stage)
            adapter = methods[target]["adapter"] if target in methods else target
            if target == reused or not isinstance(adapter, str):
                continue
            try:
                learned = adapter_info(adapter).learned
            except AdapterError:
                continue  # reported by method_params
            if learned:
                raise ConfigError(
                    f"config key methods.{name}.params.{stage}: the learned {target!r} cannot "
                    f"run inline at protocol.length_scale {length_scale(config)}: make it the "
                    "coarse stage with reuse_coarse, or a method of its own"
                )


def _check_simulator_blocks(config: dict) -> None:
    """Every split the benchmark needs is surveyed, with enough submaps in one block."""
    from .simulate.survey import block_split

    sim = config["simulator"]
    blocks = sim.get("blocks") or {}
    by_split: dict[str, list[tuple[str, int]]] = {}
    for name, b in blocks.items():
        try:
            split = block_split(name)
        except ValueError as e:
            raise ConfigError(f"config key simulator.blocks.{name}: {e}") from None
        if b.get("n_pings", 0) > 0:
            by_split.setdefault(split, []).append((name, int(b["n_pings"])))
        if (b.get("terrain") or sim.get("terrain")) == "bag":
            if not sim.get("bag_path"):
                raise ConfigError(
                    f"config key simulator.bag_path: block {name} is surveyed over terrain "
                    "bag, which needs the BAG file"
                )
            if not Path(sim["bag_path"]).is_file():
                raise ConfigError(
                    f"config key simulator.bag_path: {sim['bag_path']}: no such file (block "
                    f"{name} is surveyed over it; paths are relative to the working directory)"
                )
    if not by_split:
        raise ConfigError("config key simulator.blocks: no block has pings")
    need = set(pair_splits(config))
    missing = sorted(s for s in need if s not in by_split)
    if missing:
        raise ConfigError(
            f"config key simulator.blocks: the benchmark needs split(s) "
            f"{', '.join(missing)}, which the simulator does not survey"
        )
    ppm, step = config["submaps"]["pings_per_submap"], config["submaps"]["ping_step"]
    for s, levels in pair_splits(config).items():
        k_max = max(round(5 * (1 - r)) for r in levels)
        sizes = [(name, n, n_submaps_for(n, ppm, step)) for name, n in sorted(by_split[s])]
        if len(sizes) == 1 and sizes[0][2] <= k_max:
            name, n, n_sub = sizes[0]
            raise ConfigError(
                f"config key simulator.blocks.{name}.n_pings: {n} pings give {n_sub} "
                f"submaps; the overlap levels need at least {k_max + 1}"
            )
        for name, n, _ in sizes:
            if len(sizes) > 1 and n < ppm:
                raise ConfigError(
                    f"config key simulator.blocks.{name}.n_pings: {n} pings, fewer than one "
                    f"submap ({ppm}): a block of a split with several is cut on its own"
                )
        if max(n_sub for _, _, n_sub in sizes) <= k_max:
            listed = ", ".join(f"{name} {n_sub}" for name, _, n_sub in sizes)
            raise ConfigError(
                f"config key simulator.blocks: no block of split {s} has more than {k_max} "
                f"submaps ({listed}); the overlap levels pair submaps up to {k_max} apart "
                "within one block"
            )


def load_config(path: str | Path, overrides: dict | None = None) -> dict:
    """Read a YAML config, fill the lengths its ``protocol.length_scale`` derives
    (:func:`apply_length_scale`), validate it (filling defaults) and check it."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({e})") from e
    if overrides:
        raw = _merge(raw, overrides)
    try:
        return check_config(validate_schema(apply_length_scale(raw)))
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from e


def _merge(a: dict, b: dict) -> dict:
    out = copy.deepcopy(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
