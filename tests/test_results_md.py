"""The results page generated from a run's summary table (``mbesreg results-md``): exact
Markdown on a hand-made 2-method x 2-level summary, with and without interval and terrain
columns, and clear errors that leave nothing behind."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from mbesreg.cli import main
from mbesreg.metrics.intervals import wilson_interval
from mbesreg.results_md import level_table, results_markdown
from mbesreg.tables import summary_table_columns

NAN = math.nan

FIELDS = ("method", "overlap", "n_pairs", "n_success", "n_recalled", "recall_all", "recall",
          "rre_deg_mean", "rte_m_mean", "consistency", "ir", "fmr", "runtime_s_median",
          "runtime_s_mean")  # fmt: skip
ROWS = [
    ("fpfh_4dof", 1.0, 10, 10, 7, 0.7, 0.7, 0.11, 0.17, 1.16, 0.004, 0.0, 0.426, 1.04),
    ("fpfh_4dof", 0.2, 6, 5, 3, 0.5, 0.6, 0.21, 0.36, 2.12, 0.0005, 0.0, 0.373, 3.648),
    ("null", 1.0, 10, 10, 0, 0.0, 0.0, NAN, NAN, 2.60, NAN, NAN, 0.0, 0.0),
    ("null", 0.2, 6, 6, 0, 0.0, 0.0, NAN, NAN, 2.75, NAN, NAN, 0.0, 0.0),
]


#: The summary's columns without the intervals and the terrain (a table of one terrain and
#: no intervals, as a summary written by hand or by an earlier version reads).
PLAIN_COLUMNS = [c for c in summary_table_columns()
                 if c != "terrain" and not c.endswith(("_ci_low", "_ci_high"))]  # fmt: skip


def _summary(rows=ROWS) -> pd.DataFrame:
    """A summary table in the schema of ``PLAIN_COLUMNS``; unset columns NaN / 0."""
    records = []
    for values in rows:
        row = {
            **dict.fromkeys(PLAIN_COLUMNS, NAN),
            **dict(zip(FIELDS, values, strict=True)),
        }
        r, n = row["overlap"], row["n_pairs"]
        row.update(split="test", effective_overlap=round(0.5 * r, 2), n_errors=0, n_timeouts=0,
                   success_rate=row["n_success"] / n)  # fmt: skip
        records.append(row)
    return pd.DataFrame(records, columns=PLAIN_COLUMNS)


def _write_run(root, df: pd.DataFrame, figures=("transformation",)):
    run = root / "results" / "demo-sim"
    (run / "tables").mkdir(parents=True)
    df.to_csv(run / "tables" / "summary.csv", index=False, lineterminator="\n")
    (run / "figures").mkdir()
    for stem in figures:
        (run / "figures" / f"{stem}.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    return run


EXPECTED_BODY = """\

# Results: survey `demo-sim`, split `test`

The headline tables of one run of the benchmark, from its summary table \
(`{summary}`, which holds every aggregate). The pairs are this survey's: where the survey \
is simulated, the numbers describe the methods on that simulated seafloor, not on another \
one. Levels are the effective overlap (the paper's label, half the pair-overlap ratio).

## Registration recall over all pairs (%)

RRE < 5 deg and RTE < 10 m; a failed pair counts as a miss.

| method | 50 % | 10 % |
|---|---:|---:|
| `fpfh_4dof` | 70.0 | 50.0 |
| `null` | 0.0 | 0.0 |

## Registration recall over the successful pairs (%)

The authors' number: the pairs where the method returned no transform are left out.

| method | 50 % | 10 % |
|---|---:|---:|
| `fpfh_4dof` | 70.0 | 60.0 |
| `null` | 0.0 | 0.0 |

## Mean RRE over the recalled pairs (deg)

– where no pair is recalled.

| method | 50 % | 10 % |
|---|---:|---:|
| `fpfh_4dof` | 0.11 | 0.21 |
| `null` | – | – |

## Mean RTE over the recalled pairs (m)

– where no pair is recalled.

| method | 50 % | 10 % |
|---|---:|---:|
| `fpfh_4dof` | 0.17 | 0.36 |
| `null` | – | – |

## Consistency error (m)

Mean over the successful pairs; lower is better, and `gt` marks the floor that the jitter \
and the crop leave.

| method | 50 % | 10 % |
|---|---:|---:|
| `fpfh_4dof` | 1.16 | 2.12 |
| `null` | 2.60 | 2.75 |

## Inlier ratio of the feature matches at 2 m (%)

Mean over all pairs; the feature-based methods.

| method | 50 % | 10 % |
|---|---:|---:|
| `fpfh_4dof` | 0.40 | 0.05 |

## Feature match recall (%)

The pairs whose inlier ratio exceeds 5 %; the feature-based methods.

| method | 50 % | 10 % |
|---|---:|---:|
| `fpfh_4dof` | 0.0 | 0.0 |

## Median runtime per pair (s)

The registration call only, over all pairs of the level.

| method | 50 % | 10 % |
|---|---:|---:|
| `fpfh_4dof` | 0.426 | 0.373 |
| `null` | 0.000 | 0.000 |

## Mean runtime per pair (s)

The registration call only, over all pairs of the level.

| method | 50 % | 10 % |
|---|---:|---:|
| `fpfh_4dof` | 1.040 | 3.648 |
| `null` | 0.000 | 0.000 |

## Per method over all levels

Recall over all pairs; RRE and RTE over the recalled pairs; runtime over all pairs.

| method | pairs | recall, all pairs (%) | mean RRE (deg) | mean RTE (m) | mean runtime (s) |
|---|---:|---:|---:|---:|---:|
| `fpfh_4dof` | 16 | 62.5 | 0.14 | 0.23 | 2.018 |
| `null` | 16 | 0.0 | – | – | 0.000 |

## Figures

![Recall, RRE and RTE against effective overlap]({figure})
"""


def test_page_of_two_methods_at_two_levels(tmp_path):
    # Over all levels: fpfh_4dof recalls 7 + 3 of 16 pairs (62.5 %); RRE (0.11 * 7 + 0.21 * 3) / 10
    # = 0.14 deg, RTE (0.17 * 7 + 0.36 * 3) / 10 = 0.227 m, runtime (1.04 * 10 + 3.648 * 6) / 16
    # = 2.018 s.
    run = _write_run(tmp_path, _summary())
    docs = tmp_path / "docs"
    docs.mkdir()
    text = results_markdown(run, base=docs)
    summary = (run / "tables" / "summary.csv").as_posix()
    first, body = text.split("\n", 1)
    assert first == f"<!-- Generated from {summary}; do not edit by hand. -->"
    assert body == EXPECTED_BODY.format(
        summary=summary, figure="../results/demo-sim/figures/transformation.png"
    )
    assert (docs / "../results/demo-sim/figures/transformation.png").is_file()


def test_cli_writes_the_page_and_records_its_command(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    run = _write_run(tmp_path, _summary(), figures=("trajectory", "transformation"))
    rc = main(["results-md", "--results", "results/demo-sim", "--out", "docs/results.md"])
    assert rc == 0, capsys.readouterr().err
    text = (tmp_path / "docs" / "results.md").read_text()
    command = "mbesreg results-md --results results/demo-sim --out docs/results.md"
    assert text.splitlines()[0] == (
        f"<!-- Generated by `{command}` from results/demo-sim/tables/summary.csv; "
        "do not edit by hand. -->"
    )
    # both figures, in the page's order, relative to docs/
    assert text.endswith(
        "## Figures\n\n"
        "![Recall, RRE and RTE against effective overlap]"
        "(../results/demo-sim/figures/transformation.png)\n\n"
        "![The survey track](../results/demo-sim/figures/trajectory.png)\n"
    )
    # same table, same bytes; without --out the page goes to stdout
    before = (tmp_path / "docs" / "results.md").read_bytes()
    capsys.readouterr()
    assert main(["results-md", "--results", str(run.relative_to(tmp_path))]) == 0
    printed = capsys.readouterr().out
    assert printed.split("\n", 1)[1] == before.decode().split("\n", 1)[1].replace("../", "")


def test_intervals_and_terrain_when_the_summary_has_them(tmp_path):
    proc = _summary()
    # the same methods on a terrain where nothing is recalled
    bag = _summary([(*row[:4], 0, 0.0, 0.0, NAN, NAN, *row[9:]) for row in ROWS])
    df = pd.concat([proc.assign(terrain="procedural"), bag.assign(terrain="bag")])
    # the interval of recall over all pairs (fractions); NaN bounds where there is none
    df["recall_all_ci_low"] = [0.397, 0.188, NAN, NAN, 0.0, 0.0, NAN, NAN]
    df["recall_all_ci_high"] = [0.892, 0.812, NAN, NAN, 0.278, 0.39, NAN, NAN]
    df = df[["method", "split", "terrain", *df.columns.drop(["method", "split", "terrain"])]]
    run = _write_run(tmp_path, df)
    text = results_markdown(run, base=tmp_path)

    assert "A value in brackets is the interval the summary table gives for it" in text
    # several terrains: the per-terrain recall over all levels needs the per-pair files
    assert (
        "## Recall over all levels, per terrain (%)\n\nNeeds the run's per-pair metrics: no "
        in text
    )
    head_p, head_b = "## Terrain `procedural`\n", "## Terrain `bag`\n"
    assert text.index(head_p) < text.index(head_b)
    procedural = text[text.index(head_p) : text.index(head_b)]
    bag_part = text[text.index(head_b) : text.index("## Figures")]
    assert (
        "### Registration recall over all pairs (%)\n\n"
        "RRE < 5 deg and RTE < 10 m; a failed pair counts as a miss.\n\n"
        "| method | 50 % | 10 % |\n"
        "|---|---:|---:|\n"
        "| `fpfh_4dof` | 70.0 [39.7, 89.2] | 50.0 [18.8, 81.2] |\n"
        "| `null` | 0.0 | 0.0 |\n"
    ) in procedural
    assert (
        "| method | 50 % | 10 % |\n"
        "|---|---:|---:|\n"
        "| `fpfh_4dof` | 0.0 [0.0, 27.8] | 0.0 [0.0, 39.0] |\n"
        "| `null` | 0.0 | 0.0 |\n"
    ) in bag_part
    # columns without intervals stay plain; each terrain's rows only
    assert "| `fpfh_4dof` | 0.11 | 0.21 |" in procedural
    assert "| `fpfh_4dof` | – | – |" in bag_part and "0.11" not in bag_part
    assert "| `fpfh_4dof` | 16 | 0.0 | – | – | 2.018 |" in bag_part


def test_level_table_without_intervals_is_plain():
    df = _summary()
    assert level_table(df, "rte_m_mean").splitlines() == [
        "| method | 50 % | 10 % |",
        "|---|---:|---:|",
        "| `fpfh_4dof` | 0.17 | 0.36 |",
        "| `null` | – | – |",
    ]
    # IR and FMR list only the methods that have them, and vanish without any
    assert level_table(df, "ir", only_with_values=True).count("\n| `") == 1
    no_features = df[df["method"] == "null"]
    assert level_table(no_features, "ir", only_with_values=True) == ""


def test_a_run_without_feature_methods_has_no_feature_tables(tmp_path):
    run = _write_run(tmp_path, _summary([r for r in ROWS if r[0] == "null"]), figures=())
    text = results_markdown(run)
    assert "## Consistency error (m)" in text
    assert "Inlier ratio" not in text and "Feature match recall" not in text
    assert "## Figures" not in text  # no figure found, no figure section


def test_a_missing_summary_is_a_clear_error_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "docs" / "results.md"
    rc = main(["results-md", "--results", str(tmp_path / "results" / "nope"), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("mbesreg: error: ")
    assert "results/nope/tables/summary.csv: no summary table here" in err
    assert "Traceback" not in err
    assert not out.exists() and not (tmp_path / "docs").exists()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda df: df.drop(columns=["runtime_s_mean"]), "columns missing: runtime_s_mean"),
        (lambda df: df.assign(split="val"), "no rows of split 'test' (it holds: val)"),
        (lambda df: df.iloc[:0], "the table has no rows"),
    ],
)
def test_a_bad_summary_is_a_clear_error_and_keeps_the_old_page(tmp_path, capsys, change, message):
    run = _write_run(tmp_path, change(_summary()))
    out = tmp_path / "results.md"
    out.write_text("old page\n")
    rc = main(["results-md", "--results", str(run), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert f"{run / 'tables' / 'summary.csv'}: {message}" in err
    assert out.read_text() == "old page\n"


def test_tables_option_prints_only_the_asked_tables(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _write_run(tmp_path, _summary())
    assert main(["results-md", "--results", "results/demo-sim", "--tables", "recall_all"]) == 0
    text = capsys.readouterr().out
    first, body = text.split("\n", 1)
    assert "`mbesreg results-md --results results/demo-sim --tables recall_all`" in first
    # the page's head and its first table, nothing after it (no per-method table, no figures)
    whole = EXPECTED_BODY.format(summary="results/demo-sim/tables/summary.csv", figure="")
    assert (
        body == whole[: whole.index("## Registration recall over the successful")].rstrip() + "\n"
    )
    assert main(["results-md", "--results", "results/demo-sim", "--tables", "recall_al"]) == 2
    assert "no headline table recall_al (one of: recall_all, recall," in capsys.readouterr().err


def test_per_terrain_recall_over_all_levels_from_the_runs_files(tmp_path):
    df = pd.concat([_summary().assign(terrain=t) for t in ("sand", "plain")])
    run = _write_run(tmp_path, df)
    ids = {"sand": ["test-0.2-0", "test-1.0-0"], "plain": ["test-0.2-1", "test-1.0-1"]}
    d = run / "pairs" / "test" / "overlap~0.2"
    d.mkdir(parents=True)
    pd.DataFrame({"pair_id": [*ids["sand"], *ids["plain"]], "src_submap": [0, 0, 10, 10],
                  "block": ["test-sand"] * 2 + ["test-plain"] * 2}
                 ).to_parquet(d / "pairs.parquet")  # fmt: skip
    (run / "metrics").mkdir()
    for method, hits in (("fpfh_4dof", [1, 1, 1, 0]), ("null", [0, 0, 0, 0])):
        pd.DataFrame({"pair_id": [*ids["sand"], *ids["plain"]], "split": "test",
                      "terrain": ["sand", "sand", "plain", "plain"], "success": True,
                      "recalled": np.array(hits, bool)}
                     ).to_parquet(run / "metrics" / f"{method}.parquet")  # fmt: skip
    text = results_markdown(run, base=tmp_path)
    # each terrain's two pairs start at one submap: one cluster, so Wilson's interval
    w2 = [f"{100 * v:.1f}" for v in wilson_interval(2, 2)]
    w1 = [f"{100 * v:.1f}" for v in wilson_interval(1, 2)]
    assert (
        "| method | sand (2) | plain (2) | all (4) |\n|---|---:|---:|---:|\n"
        f"| `fpfh_4dof` | 100.0 [{w2[0]}, {w2[1]}] | 50.0 [{w1[0]}, {w1[1]}] |"
    ) in text
