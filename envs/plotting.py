"""Matplotlib figures of planned or flown UAV routes (used by ``render``, the demo and ``enjoy``).

The figures are plain :class:`matplotlib.figure.Figure` objects, not pyplot's: they need no GUI backend and no
``matplotlib.use`` (importing this module leaves the process's backend alone), ``savefig`` renders them with Agg, and
nothing keeps them alive once the caller drops them.
"""

from __future__ import annotations

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle


def new_map(figsize: tuple[float, float] = (6, 6)) -> tuple[Figure, Axes]:
    """A figure with one axes, outside pyplot.

    :param figsize: width and height in inches.
    :return: the figure and its axes.
    """
    figure = Figure(figsize=figsize)
    return figure, figure.subplots()


def finish_axes(figure: Figure, axes: Axes, title: str, equal: bool = True) -> None:
    """The common frame of every armait map: metres on both axes, a title and a small legend.

    :param figure: the figure.
    :param axes: its axes.
    :param title: the title.
    :param equal: the same scale on both axes.
    """
    if equal:
        axes.set_aspect("equal")
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    axes.set_title(title)
    axes.legend(loc="upper right", fontsize=7)
    figure.tight_layout()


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
    figure, axes = new_map()
    colours = matplotlib.colormaps["tab10"]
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
    finish_axes(figure, axes, title)
    return figure


def plot_coverage(ue_xy: np.ndarray, uav_xy: np.ndarray, radius: float, area: np.ndarray, title: str = "") -> Figure:
    """Draw the MEC env's UEs (filled when some UAV covers them), the UAVs and their coverage discs.

    :param ue_xy: UE positions (N, 2) in metres.
    :param uav_xy: UAV positions (M, 2) in metres.
    :param radius: coverage radius Z tan(theta_max) in metres.
    :param area: area width and height in metres.
    :param title: figure title.
    """
    covered = (np.linalg.norm(ue_xy[:, None, :] - uav_xy[None, :, :], axis=2) <= radius).any(axis=1)
    figure, axes = new_map()
    colours = matplotlib.colormaps["tab10"]
    for k, (x, y) in enumerate(uav_xy):
        axes.add_patch(Circle((x, y), radius, color=colours(k % 10), alpha=0.15))
        axes.scatter([x], [y], marker="^", s=70, color=colours(k % 10), edgecolors="black", zorder=4)
    axes.scatter(ue_xy[covered, 0], ue_xy[covered, 1], s=10, c="black", label=f"covered ({int(covered.sum())})")
    axes.scatter(
        ue_xy[~covered, 0],
        ue_xy[~covered, 1],
        s=10,
        facecolors="none",
        edgecolors="red",
        label=f"not covered ({int((~covered).sum())})",
    )
    axes.set_xlim(0, area[0])
    axes.set_ylim(0, area[1])
    finish_axes(figure, axes, title)
    return figure


def figure_to_rgb(figure: Figure) -> np.ndarray:
    """Render a figure to an (H, W, 3) uint8 array with Agg.

    :param figure: the figure.
    :return: its pixels.
    """
    canvas = FigureCanvasAgg(figure)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
