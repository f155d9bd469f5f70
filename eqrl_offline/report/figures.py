"""Figure pieces more than one report draws."""

from __future__ import annotations

import numpy as np


def success_grid(ax, grid: np.ndarray, ks: list[int], cs: list[int], values: bool = True, aspect: str = "equal"):
    """The fixed-schedule success heatmap: K rows (bottom up) by C columns, 0-1 on viridis, each cell's value
    written in it (``values``); returns the image for a colorbar. Missing cells are NaN (left blank)."""
    im = ax.imshow(grid, vmin=0, vmax=1, cmap="viridis", origin="lower", aspect=aspect)
    ax.set_xticks(range(len(cs)), [str(c) for c in cs])
    ax.set_yticks(range(len(ks)), [str(k) for k in ks])
    ax.set_ylabel("K (denoising steps)")
    if values:
        for i in range(len(ks)):
            for j in range(len(cs)):
                if not np.isnan(grid[i, j]):
                    ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=8,
                            color="w" if grid[i, j] < 0.6 else "k")
    return im
