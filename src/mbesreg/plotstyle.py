"""Shared look of the benchmark's figures: colours, markers and labels per method, rc settings.

Every figure takes its method styles from :func:`method_styles`, called with the full method
order of the summary table (not just the methods a panel shows), so a method keeps its colour
and marker across figures. Methods the benchmark knows (the adapters, and the learned methods
of the paper) have fixed entries in :data:`KNOWN_STYLES`; ``gt`` and ``null`` have neutral
styles (black dashed, grey dotted) and are drawn behind the methods; any other method name
gets the next unused colour of :data:`FALLBACK_COLORS`, in the order given.

:func:`rc_context` holds the matplotlib settings that make the output byte-stable and
readable (fixed DPI, TrueType fonts embedded in PDFs, a fixed SVG hash salt, grid lines).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import matplotlib as mpl

__all__ = [
    "BASELINES",
    "CLOUD_COLORS",
    "DEPTH_CMAP",
    "ERROR_CMAP",
    "FALLBACK_COLORS",
    "KNOWN_STYLES",
    "RC_PARAMS",
    "MethodStyle",
    "effective_overlap_label",
    "method_label",
    "method_styles",
    "rc_context",
]


@dataclass(frozen=True)
class MethodStyle:
    """How one method is drawn in the line plots.

    ``color`` is a matplotlib colour, ``marker`` a marker code (None: no marker),
    ``linestyle`` a line style, ``label`` the legend text, ``zorder`` the drawing order
    (baselines lower, so the methods are drawn on top of them).
    """

    color: str
    marker: str | None
    linestyle: str
    label: str
    zorder: float = 3.0

    def line_kwargs(self) -> dict:
        """Keyword arguments of ``Axes.plot`` for this style."""
        return {
            "color": self.color,
            "marker": self.marker,
            "linestyle": self.linestyle,
            "label": self.label,
            "zorder": self.zorder,
            "markersize": 5,
            "linewidth": 1.5,
        }


#: The two baselines of the benchmark, by method name.
BASELINES: tuple[str, ...] = ("gt", "null")

#: Fixed styles of the methods the benchmark ships (adapter names), of the paper's learned
#: methods, of the default config's 4-DoF variants of them and of its two-stage methods,
#: keyed by method name. gt and null are neutral: black dashed, grey dotted.
KNOWN_STYLES: dict[str, MethodStyle] = {
    "gt": MethodStyle("black", None, "--", "GT", zorder=2.0),
    "null": MethodStyle("#7f7f7f", None, ":", "Null (identity)", zorder=2.0),
    "icp": MethodStyle("#17becf", "v", "-", "ICP"),
    "gicp": MethodStyle("#1f77b4", "o", "-", "GICP"),
    "gicp_small": MethodStyle("#393b79", "s", "-", "GICP (small_gicp)"),
    "fpfh": MethodStyle("#ff7f0e", "^", "-", "FPFH"),
    "fpfh_4dof": MethodStyle("#8c564b", "<", "-", "FPFH (4-DoF)"),
    "fcgf": MethodStyle("#2ca02c", "D", "-", "FCGF"),
    "dgr": MethodStyle("#d62728", "P", "-", "DGR"),
    "predator": MethodStyle("#9467bd", "X", "-", "Predator"),
    "bathynn": MethodStyle("#e377c2", "*", "-", "BathyNN"),
    # the default config's 4-DoF variants of the learned methods: their colour, dashed
    "fcgf_4dof": MethodStyle("#2ca02c", "D", "--", "FCGF (4-DoF)"),
    "predator_4dof": MethodStyle("#9467bd", "X", "--", "Predator (4-DoF)"),
    "bathynn_4dof": MethodStyle("#e377c2", "*", "--", "BathyNN (4-DoF)"),
    # not in the paper: HeightNet, and the default config's two-stage methods (their coarse
    # stage's colour, dash-dotted)
    "heightnet": MethodStyle("#b8860b", "h", "-", "HeightNet"),
    "fpfh_4dof_gicp": MethodStyle("#8c564b", "<", "-.", "FPFH (4-DoF) + GICP"),
    "fcgf_4dof_gicp": MethodStyle("#2ca02c", "D", "-.", "FCGF (4-DoF) + GICP"),
    "dgr_gicp": MethodStyle("#d62728", "P", "-.", "DGR + GICP"),
    "predator_4dof_gicp": MethodStyle("#9467bd", "X", "-.", "Predator (4-DoF) + GICP"),
    "bathynn_4dof_gicp": MethodStyle("#e377c2", "*", "-.", "BathyNN (4-DoF) + GICP"),
}

#: Colours handed, in order, to method names without a fixed style.
FALLBACK_COLORS: tuple[str, ...] = (
    "#bcbd22",
    "#843c39",
    "#7b4173",
    "#637939",
    "#3182bd",
    "#e6550d",
    "#31a354",
    "#756bb1",
    "#de9ed6",
    "#8c6d31",
)
_FALLBACK_MARKERS: tuple[str, ...] = ("h", "p", "d", ">", "8", "H", "1", "2", "3", "4")

#: Top-view colours of the two clouds of a pair.
CLOUD_COLORS: dict[str, str] = {"ref": "#0072B2", "src": "#D55E00"}
#: Colour map of depths (deep = dark), as the authors' trajectory figure.
DEPTH_CMAP = "viridis_r"
#: Colour map of the consistency-error maps.
ERROR_CMAP = "plasma"

#: rc settings of every figure: fixed DPI, embedded TrueType fonts, fixed SVG hash salt.
RC_PARAMS: dict = {
    "figure.dpi": 100,
    "savefig.dpi": 150,
    "savefig.bbox": "standard",
    "pdf.fonttype": 42,
    "pdf.compression": 6,
    "ps.fonttype": 42,
    "svg.hashsalt": "mbesreg",
    "svg.fonttype": "path",
    "font.size": 9,
    "axes.titlesize": 9,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.6,
    "image.interpolation": "nearest",
}


def rc_context():
    """A ``matplotlib.rc_context`` with :data:`RC_PARAMS` (use it to build and save a figure)."""
    return mpl.rc_context(RC_PARAMS)


def method_label(method: str) -> str:
    """The display name of a method (its fixed label, else the name itself)."""
    style = KNOWN_STYLES.get(method)
    return style.label if style is not None else method


def method_styles(methods: Iterable[str]) -> dict[str, MethodStyle]:
    """Styles of ``methods`` (the full method order of a table), keyed by method name.

    Known names get their fixed style; the others get :data:`FALLBACK_COLORS` in the order
    they appear (then again with dash-dotted lines if there are more of them), so styles
    are stable as long as the same method order is passed.
    """
    out: dict[str, MethodStyle] = {}
    k = 0
    for m in methods:
        if m in out:
            continue
        if m in KNOWN_STYLES:
            out[m] = KNOWN_STYLES[m]
            continue
        n = len(FALLBACK_COLORS)
        out[m] = MethodStyle(
            FALLBACK_COLORS[k % n],
            _FALLBACK_MARKERS[k % len(_FALLBACK_MARKERS)],
            ("-", "-.")[(k // n) % 2],
            m,
        )
        k += 1
    return out


def effective_overlap_label(overlap: float | Sequence[float]) -> str | list[str]:
    """The paper's label of an overlap level ``r``: its effective overlap ``0.5 r`` in percent.

    ``0.6`` gives ``"30 %"``; a sequence gives a list.
    """
    if isinstance(overlap, int | float):
        return f"{round(50 * float(overlap))} %"
    return [effective_overlap_label(float(r)) for r in overlap]
