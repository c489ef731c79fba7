"""The documentation stays true to the code: every config key (by its full path, both ways:
the schema's and the shipped configs' keys are documented, every documented key exists),
adapter parameter and training parameter is documented in config/README.md; the README's
commands exist."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml
from support import ROOT

from mbesreg.config import SCHEMA_PATH
from mbesreg.learned.train import TRAIN_DEFAULTS
from mbesreg.methods import ADAPTERS, get_adapter

CONFIG_README = (ROOT / "config" / "README.md").read_text()
README = (ROOT / "README.md").read_text()


#: The header of config/README.md's key tables.
_KEY_TABLE = re.compile(r"^\| key \| default \| meaning \|$")
#: A paragraph naming the parent of the next key table's relative keys, e.g.
#: "`simulator.procedural` (the seafloor, ...):".
_PREFIX_LINE = re.compile(r"^`([\w.{},<>-]+)`[^`]*:$")
#: The schema's key patterns (``patternProperties``) by the name config/README.md gives them.
PATTERN_NAMES = {"^(train|val|test)-[A-Za-z0-9_]+$": "<split>-<label>"}


def _named(key: str) -> str:
    """A config key as config/README.md names it: a key matching a schema pattern by the
    pattern's name (``test-north`` -> ``<split>-<label>``)."""
    return next((n for p, n in PATTERN_NAMES.items() if re.fullmatch(p, key)), key)


def _expand(path: str) -> list[str]:
    """``a.{x,y}.b`` -> ``["a.x.b", "a.y.b"]`` (any number of brace groups)."""
    m = re.search(r"\{([^}]*)\}", path)
    if m is None:
        return [path]
    return [q for alt in m.group(1).split(",")
            for q in _expand(path[: m.start()] + alt + path[m.end():])]  # fmt: skip


def _row_keys(cell: str, prefixes: list[str]) -> list[str]:
    """Full key paths of one key-table row's first cell: each backticked name, relative to
    the table's prefix if it has one; without one, a name without a dot after the first
    is a sibling of the first (`` `pairs.rot_max_z_deg`, `trans_max_m` ``)."""
    names = re.findall(r"`([^`]+)`", cell)
    parent = names[0].rsplit(".", 1)[0] if names and "." in names[0] else ""
    keys = []
    for i, name in enumerate(names):
        if prefixes:
            full = [f"{pre}.{name}" for pre in prefixes]
        elif i > 0 and "." not in name and parent:
            full = [f"{parent}.{name}"]
        else:
            full = [name]
        keys += [k for f in full for k in _expand(f)]
    return keys


def documented_keys(text: str) -> set[str]:
    """Every config key path config/README.md documents: the backticked names of its
    section headings (``## `survey```) and the first cells of its key tables."""
    keys: set[str] = set()
    lines = text.splitlines()
    prose = ""
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("#"):
            keys.update(re.findall(r"`([^`]+)`", line.split("(", 1)[0]))
        if _KEY_TABLE.match(line):
            m = _PREFIX_LINE.match(prose)
            prefixes = _expand(m.group(1)) if m else []
            i += 2  # the header and its |---| line
            while i < len(lines) and lines[i].startswith("| "):
                keys.update(_row_keys(lines[i].split("|")[1], prefixes))
                i += 1
            continue
        if line.strip() and not line.startswith("|"):
            prose = line.strip()
        i += 1
    return keys


def schema_keys(schema: dict) -> tuple[set[str], set[str]]:
    """``(every key path, the leaf paths)`` of the config schema (``$ref`` resolved); an
    object whose keys are free names (``methods``) is a leaf."""
    defs = schema.get("$defs", {})
    paths: set[str] = set()
    leaves: set[str] = set()

    def walk(props: dict, prefix: str, patterns: dict | None = None) -> None:
        named = [(PATTERN_NAMES[p], v) for p, v in (patterns or {}).items()]
        for k, v in [*props.items(), *named]:
            if "$ref" in v:
                v = {**defs[v["$ref"].split("/")[-1]], **v}
            paths.add(prefix + k)
            if "properties" in v:
                walk(v["properties"], prefix + k + ".", v.get("patternProperties"))
            else:
                leaves.add(prefix + k)

    walk(schema["properties"], "")
    return paths, leaves


def config_keys(config: dict, prefix: str = "") -> tuple[set[str], set[str]]:
    """``(every key path, the leaf paths)`` of a config file: a mapping's keys are paths
    (an empty one has no leaves), what is under ``methods`` is method names, a block's
    ``vehicle`` holds keys of ``simulator.vehicle``."""
    paths, leaves = set(), set()
    for k, v in config.items():
        path = prefix + (_named(str(k)) if prefix == "simulator.blocks." else str(k))
        paths.add(path)
        if isinstance(v, dict) and path != "methods":
            block_vehicle = prefix.startswith("simulator.blocks.") and k == "vehicle"
            sub_paths, sub_leaves = config_keys(v, "simulator.vehicle." if block_vehicle
                                                else path + ".")  # fmt: skip
            paths |= sub_paths
            leaves |= sub_leaves
        else:
            leaves.add(path)
    return paths, leaves


SCHEMA = yaml.safe_load(SCHEMA_PATH.read_text())
DOCUMENTED = documented_keys(CONFIG_README)


def test_the_key_parser_reads_config_readmes_forms():
    text = (
        "## `a`, `b` (section)\n\n| key | default | meaning |\n|---|---|---|\n"
        "| `a.x`, `y`, `a.z.{p,q}` | | |\n\n`b.c` (a group):\n\n"
        "| key | default | meaning |\n|---|---|---|\n| `u`, `v` | `1` | |\n"
    )
    assert documented_keys(text) == {"a", "b", "a.x", "a.y", "a.z.p", "a.z.q", "b.c.u", "b.c.v"}


def test_every_schema_key_is_documented_by_its_full_path():
    _, leaves = schema_keys(SCHEMA)
    missing = sorted(leaves - DOCUMENTED)
    assert not missing, f"config/README.md does not document: {missing}"


def test_every_documented_key_is_in_the_schema():
    paths, _ = schema_keys(SCHEMA)
    unknown = sorted(DOCUMENTED - paths)
    assert not unknown, f"config/README.md documents keys the schema does not have: {unknown}"


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "config").glob("*.yaml")))
def test_every_key_of_the_shipped_configs_is_in_the_schema_and_documented(name):
    paths, leaves = config_keys(yaml.safe_load((ROOT / "config" / name).read_text()))
    unknown = sorted(paths - schema_keys(SCHEMA)[0])
    assert not unknown, f"config/{name}: keys the schema does not have {unknown}"
    missing = sorted(leaves - DOCUMENTED)
    assert not missing, f"config/{name}: undocumented keys {missing}"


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
    for target in ("install", "test", "test-fast", "benchmark", "bench", "lint"):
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
