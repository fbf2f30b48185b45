"""One look for every plot a run writes: the same fonts, sizes, colours, title and footer.

Plots use matplotlib's Agg canvas directly (no pyplot, no global backend or rc state), so a
service can draw from any thread. Maps are drawn in world ENU metres, north up, with
:func:`scale_bar` and :func:`north_arrow`. Colours: :data:`UAV_COLORS` per UAV (UAV i gets
``uav_color(i)``), :data:`COLORS` for the states a plot shows.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

DPI = 110
FONT_SIZE = 9.0
TITLE_SIZE = 12.0
# Colour-blind-safe set (Okabe-Ito, wine for its black), then tab10's remainder for larger fleets.
UAV_COLORS = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00", "#F0E442", "#882255",
              "#7f7f7f", "#8c564b", "#bcbd22", "#17becf")
COLORS = {
    "seen": "#9fd89a",         # covered by a camera footprint
    "detectable": "#2e8b3e",   # covered where a target would be detectable
    "missed": "#e8786e",       # inside the region, never seen
    "outside": "#f2f2f2",      # outside the region
    "keep_out": "#6b6b6b",     # keep-out zones
    "region": "#222222",       # region and sub-area outlines
    "grid": "#d0d0d0",
}


def uav_color(uav_id: int) -> str:
    """The colour of UAV ``uav_id`` (1-based) in every plot."""
    return UAV_COLORS[(int(uav_id) - 1) % len(UAV_COLORS)]


def new_figure(width_in: float, height_in: float) -> tuple[Any, Any]:
    """(figure, axes) on an Agg canvas, constrained layout, styled axes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained", facecolor="white")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    style_axes(ax)
    return fig, ax


def style_axes(ax) -> None:
    ax.tick_params(labelsize=FONT_SIZE, direction="out", length=3)
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    ax.xaxis.label.set_size(FONT_SIZE + 0.5)
    ax.yaxis.label.set_size(FONT_SIZE + 0.5)


def title(ax, main: str, sub: str = "") -> None:
    """A bold title and, under it, a smaller grey line of context (scenario, seed, what is counted)."""
    ax.set_title(main, loc="left", fontsize=TITLE_SIZE, fontweight="bold", pad=FONT_SIZE + 12 if sub else 8)
    if sub:
        ax.annotate(sub, xy=(0.0, 1.0), xycoords="axes fraction", xytext=(0, 5), textcoords="offset points",
                    fontsize=FONT_SIZE, color="#444444", ha="left", va="bottom")


def legend(ax, handles=None, **kw) -> Any:
    """The legend in the plots' one style (framed, small type); ``kw`` as for ``Axes.legend``."""
    opts = {"fontsize": FONT_SIZE - 0.5, "frameon": True, "framealpha": 0.92, "edgecolor": "#bbbbbb",
            "fancybox": False}
    opts.update(kw)
    return ax.legend(handles=handles, **opts) if handles is not None else ax.legend(**opts)


def nice_length(span: float) -> float:
    """A round length (1, 2 or 5 times a power of ten) near a fifth of ``span``."""
    target = max(span, 1e-9) / 5.0
    p = 10.0 ** math.floor(math.log10(target))
    for f in (5.0, 2.0, 1.0):
        if f * p <= target:
            return f * p
    return p


def scale_bar(ax, span_m: float, loc: str = "lower left") -> None:
    """A scale bar of a round length (:func:`nice_length` of ``span_m``) in data metres."""
    from matplotlib.font_manager import FontProperties
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    length = nice_length(span_m)
    label = f"{length / 1000:g} km" if length >= 1000 else f"{length:g} m"
    bar = AnchoredSizeBar(ax.transData, length, label, loc, pad=0.5, sep=4, color="black", frameon=True,
                          size_vertical=span_m / 250.0, fontproperties=FontProperties(size=FONT_SIZE))
    bar.patch.set_alpha(0.85)
    bar.patch.set_edgecolor("#bbbbbb")
    bar.set_zorder(10)
    ax.add_artist(bar)


def north_arrow(ax, x: float = 0.965, y: float = 0.985) -> None:
    """An arrow marked N pointing up (world +y is north), its tip at axes fraction (x, y)."""
    ax.annotate("N", xy=(x, y), xytext=(x, y - 0.075), xycoords="axes fraction", textcoords="axes fraction",
                ha="center", va="top", fontsize=FONT_SIZE + 2, fontweight="bold",
                arrowprops={"facecolor": "black", "edgecolor": "black", "width": 3.5, "headwidth": 11,
                            "headlength": 11},
                bbox={"boxstyle": "round,pad=0.2", "facecolor": "white", "edgecolor": "none", "alpha": 0.8},
                zorder=10)


def footer(fig, text: str) -> None:
    """A small grey line at the bottom of the figure (e.g. how the figure was computed)."""
    fig.text(0.005, 0.003, text, fontsize=FONT_SIZE - 1.5, color="#666666", ha="left", va="bottom")


def save(fig, path: str | Path) -> Path:
    """Write the figure as PNG; returns the path."""
    path = Path(path)
    fig.savefig(str(path), dpi=DPI, facecolor="white")
    return path
