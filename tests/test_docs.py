"""The documentation stays true to the code: every config key, adapter parameter and
training parameter is documented in config/README.md; the README's commands exist."""

from __future__ import annotations

import re

import pytest
import yaml
from support import ROOT

from mbesreg.learned.train import TRAIN_DEFAULTS
from mbesreg.methods import ADAPTERS, get_adapter

CONFIG_README = (ROOT / "config" / "README.md").read_text()
README = (ROOT / "README.md").read_text()


def _schema_keys(props: dict, defs: dict, prefix: str = "") -> list[str]:
    keys = []
    for k, v in props.items():
        if "$ref" in v:
            v = {**defs[v["$ref"].split("/")[-1]], **v}
        keys.append(prefix + k)
        if v.get("type") == "object" and "properties" in v:
            keys += _schema_keys(v["properties"], defs, prefix + k + ".")
    return keys


def test_every_config_key_is_documented():
    schema = yaml.safe_load((ROOT / "src" / "mbesreg" / "config.schema.yaml").read_text())
    missing = [k for k in _schema_keys(schema["properties"], schema["$defs"])
               if k.rsplit(".", 1)[-1] not in CONFIG_README]  # fmt: skip
    assert not missing, missing


@pytest.mark.parametrize("adapter", sorted(ADAPTERS))
def test_every_adapter_parameter_is_documented(adapter):
    params = getattr(get_adapter(adapter), "DEFAULTS", {})
    row = re.search(rf"^\| [^|]*`{adapter}`[^|]*\|.*$", CONFIG_README, re.M)
    assert row, f"no row for adapter {adapter}"
    missing = [p for p in params if f"`{p}`" not in row.group(0)]
    assert not missing, (adapter, missing)


@pytest.mark.parametrize("method", sorted(TRAIN_DEFAULTS))
def test_every_training_parameter_is_documented(method):
    rows = "\n".join(re.findall(rf"^\| `{method}` \|.*$", CONFIG_README, re.M))
    keys = {k for table in TRAIN_DEFAULTS[method].values() for k in table}
    missing = sorted(k for k in keys if f"`{k}`" not in rows)
    assert not missing, (method, missing)


def test_readme_commands_exist():
    makefile = (ROOT / "Makefile").read_text()
    for target in ("install", "test", "benchmark", "bench", "lint"):
        assert f"make {target}" in README
        assert re.search(rf"^{target}:", makefile, re.M), target
    ci = (ROOT / ".ci" / "run").read_text()
    assert "make test" in ci
    for path in ("config/tiny.yaml", "config/real-r2sonic.yaml", "profiles/slurm"):
        assert path in README
        assert (ROOT / path).exists()
