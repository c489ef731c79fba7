"""The documentation stays true to the code: every config key, adapter parameter and
training parameter is documented in config/README.md; the README's commands exist."""

from __future__ import annotations

import re
from pathlib import Path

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


# Markdown links and images, [text](target) or [text](target "title").
_LINK = re.compile(r"!?\[[^\]]*\]\(\s*([^)\s]+)(?:\s+\"[^\"]*\")?\s*\)")
_CODE = re.compile(r"```.*?```|`[^`\n]*`", re.S)


def _documents():
    docs = sorted((ROOT / "docs").rglob("*.md"))
    return [ROOT / "README.md", ROOT / "config" / "README.md", *docs]


def test_every_relative_link_resolves():
    docs = _documents()
    assert len(docs) >= 8, docs  # README, config/README and the docs/ pages
    broken = []
    for doc in docs:
        for target in _LINK.findall(_CODE.sub("", doc.read_text())):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue  # a URL or an anchor in the same page
            path = (doc.parent / target.split("#", 1)[0]).resolve()
            if not path.exists():
                broken.append(f"{doc.relative_to(ROOT)}: {target}")
    assert not broken, broken


_CITED = r"(\d+(?:\.\d+)?(?:(?:, | and |-)\d+(?:\.\d+)?)*)"


def _sections(doc: str) -> set[str]:
    text = (ROOT / "docs" / doc).read_text()
    return set(re.findall(r"^#{2,3} (\d+(?:\.\d+)?)[. ]", text, re.M))


def test_citations_of_the_protocol_and_reference_notes_resolve():
    """ "protocol section N" cites docs/protocol.md, "reference notes N.M" cites
    docs/reference-implementation.md: each cited section exists, and nothing cites the
    documents' old place outside the repository."""
    protocol = _sections("protocol.md")
    notes = _sections("reference-implementation.md")
    assert {"0", "3", "5", "6"} <= protocol and {"1.7", "4", "4.1", "4.6", "6"} <= notes
    kinds = {".py", ".smk", ".yaml", ".md"}
    files = [p for d in ("src", "workflow", "config", "tests", "benchmarks", "docs")
             for p in sorted((ROOT / d).rglob("*")) if p.suffix in kinds]  # fmt: skip
    missing, outside, n = [], [], 0
    for path in [*files, ROOT / "README.md", ROOT / "Snakefile"]:
        text = " ".join(path.read_text().split())  # a citation may wrap
        if "shared/docs" in text and path != Path(__file__).resolve():
            outside.append(str(path.relative_to(ROOT)))
        for kind, known, pattern in (
            ("protocol", protocol, rf"protocol(?: sections?)? {_CITED}"),
            ("reference notes", notes, rf"reference notes(?: sections?)? {_CITED}"),
        ):
            for group in re.findall(pattern, text):
                for section in re.split(r", | and |-", group):
                    n += 1
                    if section not in known:
                        missing.append(f"{path.relative_to(ROOT)}: {kind} {section}")
    assert n >= 40, n  # the code cites them throughout
    assert not missing, missing
    assert not outside, outside
