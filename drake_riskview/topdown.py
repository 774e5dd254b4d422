"""A generic top-down plot: occupancy (or just the scene extent), named paths in given colours and an
optional heat map, written atomically as a PNG.

Thin layer over figures.py's drawing helpers (occupancy image, shared path colours), so that the
pre-loop main job and later stages (executed paths, risk heat maps) draw the same way.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from drake_riskview.figures import (
    FigureConfig,
    _new_figure,
    grid_extent,
    plot_occupancy,
    plot_paths,
    plot_start_goal,
    save_figure,
)
from drake_riskview.grid import GridSpec


def save_topdown(
    out: str | os.PathLike,
    *,
    grid: GridSpec | None = None,
    occupied=None,  # [grid.shape] bool, optional
    extent=None,  # (x_min, x_max, y_min, y_max) metres, used when there is no grid
    paths: Mapping[str, object] | None = None,  # {name: [K, 2|3] metres}
    colors: Mapping[str, tuple] | None = None,  # {name: RGB in [0, 1]}; default figures' colours
    heat=None,  # [grid.shape] float, drawn over the occupancy (e.g. a risk field)
    heat_label: str = "",
    heat_cmap: str | None = None,
    start_goal: tuple | None = None,  # ([2], [2]) metres
    title: str = "",
    cfg: FigureConfig | None = None,
) -> Path:
    """Draw and write the top-down PNG `out`; returns its path."""
    cfg = cfg or FigureConfig()
    fig = _new_figure(cfg)
    ax = fig.add_subplot(1, 1, 1)
    if grid is not None and occupied is not None:
        plot_occupancy(ax, grid, occupied, cfg=cfg)
    if grid is not None and heat is not None:
        h = np.asarray(heat, dtype=float).reshape(grid.shape)
        im = ax.imshow(h.T, origin="lower", extent=grid_extent(grid), interpolation="nearest",
                       cmap=heat_cmap or cfg.risk_colormap, alpha=0.8)
        fig.colorbar(im, ax=ax, label=heat_label)
    if extent is not None:
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_aspect("equal")
    if paths:
        plot_paths(ax, paths, cfg=cfg, colors=colors)
    if start_goal is not None:
        plot_start_goal(ax, start_goal[0], start_goal[1], cfg=cfg)
    if title:
        ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:
        # Outside the axes: a legend inside would hide part of the map.
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small", framealpha=0.85)
    return save_figure(fig, out)
