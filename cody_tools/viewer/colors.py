"""Colour maps of the point colourings and their legend."""

from __future__ import annotations

import html

import numpy as np

from ..analysis.coloring import LABELS

CATEGORICAL = frozenset({"episode"})
CONTINUOUS_MAP = "viridis"
CATEGORY_MAP = "tab10"


def _cmap(name: str):
    import matplotlib

    return matplotlib.colormaps[name]


def to_rgb(values: np.ndarray, categorical: bool = False) -> np.ndarray:
    """(N,) values -> (N, 3) uint8 colours: viridis over [min, max], or tab10 per integer value."""
    v = np.asarray(values, dtype=np.float64)
    if categorical:
        rgba = _cmap(CATEGORY_MAP)(np.mod(v.astype(np.int64), 10))
    else:
        lo, hi = (float(v.min()), float(v.max())) if len(v) else (0.0, 1.0)
        t = (v - lo) / (hi - lo) if hi > lo else np.full_like(v, 0.5)
        rgba = _cmap(CONTINUOUS_MAP)(t)
    return (np.asarray(rgba)[:, :3] * 255).round().astype(np.uint8)


def _css(rgb: np.ndarray) -> str:
    return f"rgb({int(rgb[0])},{int(rgb[1])},{int(rgb[2])})"


def legend_html(values: np.ndarray, coloring: str, label: str | None = None) -> str:
    """A small HTML legend: a colour bar with min and max, or one swatch per episode."""
    label = html.escape(label or LABELS.get(coloring, coloring))
    v = np.asarray(values, dtype=np.float64)
    if coloring in CATEGORICAL:
        cats = np.unique(v.astype(np.int64))
        swatches = "".join(
            f'<span style="display:inline-block;margin:0 6px 2px 0"><span style="display:inline-block;'
            f'width:10px;height:10px;background:{_css(to_rgb(np.array([c]), True)[0])};margin-right:3px">'
            f'</span>{int(c)}</span>' for c in cats)
        return f'<div style="font-size:0.8em;padding:0 0.5em"><b>{label}</b><br>{swatches}</div>'
    stops = to_rgb(np.linspace(0.0, 1.0, 9))
    gradient = ", ".join(f"{_css(c)} {i * 12.5:g}%" for i, c in enumerate(stops))
    lo, hi = (float(v.min()), float(v.max())) if len(v) else (0.0, 0.0)
    return (f'<div style="font-size:0.8em;padding:0 0.5em"><b>{label}</b>'
            f'<div style="height:12px;border-radius:2px;background:linear-gradient(to right, {gradient})"></div>'
            f'<div style="display:flex;justify-content:space-between"><span>{lo:.3g}</span>'
            f'<span>{hi:.3g}</span></div></div>')
