"""Matplotlib figures shared by the reproductions (headless: the Agg backend).

The figures here are made by :func:`subplots`, without pyplot (whose import costs about a
third of a second more than matplotlib's figure and Agg canvas). ``figures.plt`` still gives
pyplot, imported on first use, set to Agg.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

COLOURS = {
    "shape": "tab:blue",
    "goal": "tab:orange",
    "greedy": "tab:red",
    "hierarchical": "tab:green",
}


def __getattr__(name: str) -> Any:
    if name == "plt":  # pyplot on demand (figures.plt.subplots, as before)
        import matplotlib.pyplot as plt

        return plt
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def subplots(nrows: int = 1, ncols: int = 1, **kwargs: Any) -> tuple[Figure, Any]:
    """Like ``pyplot.subplots`` (``figsize``, ``squeeze``, …), for a figure that pyplot does
    not manage (drawn on an Agg canvas; nothing to close)."""
    figure_keys = ("figsize", "dpi", "layout")
    fig = Figure(**{k: kwargs.pop(k) for k in figure_keys if k in kwargs})
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kwargs)


def learning_curves(
    curves: Mapping[str, np.ndarray],
    *,
    xlabel: str = "update",
    ylabel: str = "cost of the noise-free roll-out",
    x_scale: float = 1.0,
    log: bool = False,
    title: str = "",
):
    """Mean ± std over sessions per label; ``curves[label]`` is (sessions, updates + 1)."""
    fig, ax = subplots(figsize=(6, 4))
    for label, c in curves.items():
        c = np.asarray(c, dtype=float)
        x = np.arange(c.shape[1]) * x_scale
        mean, std = c.mean(0), c.std(0)
        colour = COLOURS.get(label.split()[0])
        ax.plot(x, mean, label=label, color=colour)
        ax.fill_between(x, mean - std, mean + std, alpha=0.25, color=colour)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if log:
        ax.set_yscale("log")
    ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def stacked_bars(
    components: Mapping[str, Mapping[str, Sequence[float]]],
    *,
    component_colours: Mapping[str, str],
    title: str = "",
    ylabel: str = "cost",
):
    """Bars per (label, primitive), stacked by component; ``components[label][name]`` is per DMP.

    The total of each label is drawn as a red marker above its pair of bars (as in Fig. 8).
    """
    fig, ax = subplots(figsize=(8, 4))
    labels = list(components)
    width = 0.38
    for i, label in enumerate(labels):
        comps = components[label]
        n_prims = len(next(iter(comps.values())))
        total = 0.0
        for d in range(n_prims):
            bottom = 0.0
            x = i + (d - (n_prims - 1) / 2) * width
            for name, values in comps.items():
                v = float(values[d])
                ax.bar(
                    x,
                    v,
                    width * 0.95,
                    bottom=bottom,
                    color=component_colours[name],
                    label=name if i == 0 and d == 0 else None,
                    edgecolor="k",
                    linewidth=0.4,
                )
                bottom += v
            ax.text(x, bottom, f"DMP {d + 1}", ha="center", va="bottom", fontsize=7)
            total += bottom
        ax.plot(i, total, "o", color="tab:red", label="total" if i == 0 else None)
        ax.text(i + 0.05, total, f"{total:.0f}", color="tab:red", fontsize=8, va="bottom")
    ax.set_xticks(range(len(labels)), labels)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def save(fig, path) -> None:
    """Save a figure as PNG atomically and close it."""
    import io

    from torchdmp.checkpoint import atomic_write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    close(fig)
    atomic_write_bytes(path, buf.getvalue())


def close(fig) -> None:
    """Close a figure if pyplot manages it (one of :func:`subplots` needs nothing)."""
    plt = sys.modules.get("matplotlib.pyplot")
    if plt is not None:
        plt.close(fig)
