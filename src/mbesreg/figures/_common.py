"""What the figure modules share: byte-stable saving, reading a summary, method families.

* :func:`save_figure` writes PNG / PDF / SVG without dates or versions (atomically).
* :func:`summary_frame` reads a summary table (or takes one) and checks its columns;
  :func:`pick_split`, :func:`method_order` and :func:`terrain_note` pick and describe the
  rows a figure shows.
* :func:`method_family` sorts a method into one of :data:`FAMILIES` by its adapter, and
  :func:`family_rows` groups a method order into the small multiples of the summary and
  registrability figures: one group per family, the baselines (``gt``, ``null``) drawn in
  every group as references.
* :func:`offsets` spreads the methods of one axes sideways around their x value, so their
  error bars do not hide each other.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from .. import plotstyle
from .._atomic import atomic_file

__all__ = [
    "ADAPTER_FAMILIES",
    "FAMILIES",
    "PDF_METADATA",
    "PNG_METADATA",
    "FamilyRow",
    "family_rows",
    "method_family",
    "method_order",
    "offsets",
    "percent",
    "pick_split",
    "save_figure",
    "summary_frame",
    "terrain_note",
]

#: Metadata that matplotlib would otherwise fill with dates and versions.
PNG_METADATA = {"Software": None}
PDF_METADATA = {"CreationDate": None, "ModDate": None, "Producer": None, "Creator": None}

#: The method families, in drawing order: key -> title of its panels.
FAMILIES: dict[str, str] = {
    "baseline": "Baselines",
    "local": "Local (ICP, GICP)",
    "feature": "Classical features (FPFH)",
    "learned": "Learned",
    "ours": "Ours (HeightNet) and two-stage",
    "other": "Other methods",
}

#: The family of each built-in adapter; any other adapter (``external``, a plugin) is
#: ``other``.
ADAPTER_FAMILIES: dict[str, str] = {
    "gt": "baseline",
    "null": "baseline",
    "icp": "local",
    "gicp": "local",
    "gicp_small": "local",
    "fpfh": "feature",
    "fpfh_4dof": "feature",
    "fcgf": "learned",
    "dgr": "learned",
    "predator": "learned",
    "bathynn": "learned",
    "heightnet": "ours",
    "two_stage": "ours",
}


# ---------------------------------------------------------------------------------------------
# Saving


@contextlib.contextmanager
def _pdf_images_copied():
    """While active, matplotlib's PDF writer keeps a copy of each image it is given.

    For every rasterised artist, matplotlib's mixed-mode renderer paints a canvas the size
    of the whole figure, crops it with a slice and hands the PDF writer that view, which
    keeps it until the file is closed: every full-figure canvas stays alive. The example-pair
    figure (21 rows, about 80 rasterised point clouds) then needs about 3.2 GB to write
    its PDF; with the cropped pixels copied it needs 0.02 GB. The bytes written are the same.
    """
    from matplotlib.backends import backend_pdf

    original = backend_pdf.PdfFile.imageObject

    def image_object(self, image):
        if isinstance(image, np.ndarray) and image.base is not None:
            image = np.array(image)  # a copy, not a view that pins its whole canvas
        return original(self, image)

    backend_pdf.PdfFile.imageObject = image_object
    try:
        yield
    finally:
        backend_pdf.PdfFile.imageObject = original


def save_figure(fig: Figure, *paths: str | Path) -> None:
    """Write ``fig`` to each path (format from the suffix: ``.png``, ``.pdf``, ``.svg``).

    Dates, software and producer entries are left out and the rc settings of
    :func:`mbesreg.plotstyle.rc_context` apply, so the same figure gives the same bytes.
    Each file is written atomically. A PDF keeps only the cropped pixels of each rasterised
    artist in memory (:func:`_pdf_images_copied`).
    """
    if not paths:
        raise ValueError("no output path given")
    with plotstyle.rc_context():
        for path in paths:
            fmt = Path(path).suffix.lower().lstrip(".")
            if fmt == "png":
                meta = PNG_METADATA
            elif fmt == "pdf":
                meta = PDF_METADATA
            elif fmt == "svg":
                meta = {"Date": None, "Creator": None}
            else:
                raise ValueError(f"{path}: unsupported figure format {fmt!r}")
            copied = _pdf_images_copied() if fmt == "pdf" else contextlib.nullcontext()
            with atomic_file(path) as tmp, copied:
                fig.savefig(tmp, format=fmt, metadata=meta)


# ---------------------------------------------------------------------------------------------
# Summary rows


def summary_frame(
    summary: pd.DataFrame | str | Path, columns: Iterable[str] = ()
) -> tuple[pd.DataFrame, str]:
    """The summary table (read from ``summary.csv`` if a path) and the name of its source.

    Raises ValueError naming the file (or "the summary table") when one of ``columns``,
    or ``method``, ``split`` or ``effective_overlap``, is missing.
    """
    from ..tables import read_summary

    if isinstance(summary, pd.DataFrame):
        df, source = summary, "the summary table"
    else:
        df, source = read_summary(summary), str(summary)
    need = ["method", "split", "effective_overlap", *columns]
    missing = [c for c in dict.fromkeys(need) if c not in df.columns]
    if missing:
        raise ValueError(f"{source}: no column {', '.join(missing)}")
    return df, source


def pick_split(df: pd.DataFrame, split: str | None) -> str:
    """``split`` if the table holds it; None: the only split, else ``test``."""
    splits = list(dict.fromkeys(df["split"]))
    if split is not None:
        if split not in splits:
            raise ValueError(f"split {split!r} is not in the summary (it has {splits})")
        return split
    if len(splits) == 1:
        return splits[0]
    if "test" in splits:
        return "test"
    raise ValueError(f"the summary holds several splits {splits}; pass split=")


def terrain_note(df: pd.DataFrame, terrain: str | None) -> str:
    """How a figure of one terrain names it: ``""`` for a table of one terrain, else
    ``", pooled over N terrains"`` (``terrain`` None) or ``", terrain NAME"``."""
    from ..tables import ALL_TERRAINS

    if "terrain" not in df.columns:
        return ""
    names = [t for t in dict.fromkeys(df["terrain"].astype(str)) if t != ALL_TERRAINS]
    if terrain is None or terrain == ALL_TERRAINS:
        return f", pooled over {len(names)} terrains" if len(names) > 1 else ""
    return f", terrain {terrain}"


def method_order(df: pd.DataFrame, methods: Sequence[str] | None) -> list[str]:
    """The methods of ``df`` in the order of ``methods`` (default: of the table)."""
    present = list(dict.fromkeys(df["method"]))
    if methods is None:
        return present
    return [m for m in methods if m in present]


def percent(fraction: pd.Series | np.ndarray) -> np.ndarray:
    """A fraction column in percent, rounded so that 0.3 gives exactly 30."""
    return np.round(100.0 * np.asarray(fraction, dtype=np.float64), 6)


def offsets(n: int, spacing: float) -> np.ndarray:
    """Sideways offsets of ``n`` methods drawn at one x: ``(k - (n - 1) / 2) / n * 0.4 *
    spacing`` for the k-th, so the spread fills 40 % of the spacing between x values."""
    k = np.arange(n, dtype=np.float64)
    return (k - (n - 1) / 2) / max(n, 1) * 0.4 * spacing


# ---------------------------------------------------------------------------------------------
# Method families


def method_family(method: str, adapter: str | None = None) -> str:
    """The family key (:data:`FAMILIES`) of a method, from its adapter.

    Without ``adapter``, the method name is taken as the adapter (the built-in methods are
    named after theirs), so ``gt`` and ``null`` are baselines and an unknown name is
    ``other``.
    """
    return ADAPTER_FAMILIES.get(adapter if adapter is not None else method, "other")


@dataclass(frozen=True)
class FamilyRow:
    """One group of the small multiples: ``family`` (a :data:`FAMILIES` key), its
    ``title``, its ``methods`` (in the given order) and the ``baselines`` drawn with them."""

    family: str
    title: str
    methods: tuple[str, ...]
    baselines: tuple[str, ...]

    @property
    def drawn(self) -> tuple[str, ...]:
        """The methods then the baselines: what the group's axes draw, in legend order."""
        return (*self.methods, *self.baselines)


def family_rows(order: Sequence[str], adapters: Mapping[str, str] | None = None) -> list[FamilyRow]:
    """The methods of ``order`` grouped by family (families in :data:`FAMILIES` order).

    ``adapters`` maps a method to its adapter (:func:`method_family`; a method without an
    entry is looked up by its name). The baselines join every group; with no other method
    they are the only group. An empty ``order`` gives no group.
    """
    adapters = adapters or {}
    fam = {m: method_family(m, adapters.get(m)) for m in order}
    baselines = tuple(m for m in order if fam[m] == "baseline")
    rows = []
    for key, title in FAMILIES.items():
        members = tuple(m for m in order if fam[m] == key)
        if key != "baseline" and members:
            rows.append(FamilyRow(key, title, members, baselines))
    if not rows and baselines:
        rows.append(FamilyRow("baseline", FAMILIES["baseline"], baselines, ()))
    return rows
