"""Matplotlib figures of planned or flown UAV routes (used by ``render``, the demo and ``enjoy``)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402


def plot_routes(
    instance: dict[str, np.ndarray],
    routes: list[list[int]],
    title: str = "",
    uav_xy: np.ndarray | None = None,
) -> Figure:
    """Draw the devices (sized by data), the depot and one closed route per UAV.

    :param instance: ``depot_xy``, ``devices_xy`` (metres) and ``data_mb``.
    :param routes: device indices per UAV in visiting order (depot excluded).
    :param title: figure title.
    :param uav_xy: current UAV positions to mark, if the routes are still being flown.
    """
    depot, xy, data = instance["depot_xy"], instance["devices_xy"], instance["data_mb"]
    visited = np.zeros(len(xy), dtype=bool)
    figure, axes = plt.subplots(figsize=(6, 6))
    colours = plt.get_cmap("tab10")
    for k, route in enumerate(routes):
        if not route:
            continue
        visited[route] = True
        path = np.vstack([depot, xy[route], depot])
        axes.plot(path[:, 0], path[:, 1], "-", lw=1.2, color=colours(k % 10), label=f"UAV {k} ({len(route)})")
    axes.scatter(xy[visited, 0], xy[visited, 1], s=6 + 10 * data[visited], c="black", zorder=3)
    axes.scatter(
        xy[~visited, 0],
        xy[~visited, 1],
        s=6 + 10 * data[~visited],
        facecolors="none",
        edgecolors="red",
        zorder=3,
        label=f"uncollected ({int((~visited).sum())})",
    )
    axes.scatter([depot[0]], [depot[1]], marker="s", s=80, c="gold", edgecolors="black", zorder=4, label="depot")
    if uav_xy is not None:
        axes.scatter(uav_xy[:, 0], uav_xy[:, 1], marker="^", s=60, c="blue", zorder=5, label="UAVs")
    axes.set_aspect("equal")
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    axes.set_title(title)
    axes.legend(loc="upper right", fontsize=7)
    figure.tight_layout()
    return figure


def figure_to_rgb(figure: Figure) -> np.ndarray:
    """Render a figure to an (H, W, 3) uint8 array and close it."""
    figure.canvas.draw()
    image = np.asarray(figure.canvas.buffer_rgba())[..., :3].copy()
    plt.close(figure)
    return image
