"""Maps of geographic plans, drawn without a basemap: true scale (equal axes in metres of the plan's azimuthal
equidistant frame, a scale bar), a north arrow and a light graticule of latitude and longitude. Nothing is downloaded:
a report renders offline, and the plan's GeoJSON file opens on any web map for the streets beneath it.

The figures are plain :class:`matplotlib.figure.Figure` objects (:mod:`armait_envs.plotting`'s), rendered by the caller.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from armait.geo import GeoPlace, LocalFrame

#: Graticule steps in degrees, from about 1 m to about 100 km apart.
DEGREE_STEPS = tuple(mantissa * 10.0**exponent for exponent in range(-5, 1) for mantissa in (1, 2, 5))
#: How many graticule lines of each kind a map aims at, at most.
MAX_LINES = 6
GRATICULE_COLOUR = "0.82"


def nice_length(limit: float) -> float:
    """The largest 1, 2 or 5 times a power of ten that is at most ``limit`` (a scale bar's length).

    :param limit: a positive length
    """
    exponent = math.floor(math.log10(limit))
    return max(m * 10.0**exponent for m in (1, 2, 5) if m * 10.0**exponent <= limit * (1 + 1e-12))


def length_label(metres: float) -> str:
    """'500 m', '2 km'."""
    return f"{metres / 1000:g} km" if metres >= 1000 else f"{metres:g} m"


def degree_label(value: float, step: float, positive: str, negative: str) -> str:
    """'48.86°N' with as many decimals as the graticule's step needs."""
    decimals = max(0, -math.floor(math.log10(step) + 1e-9))
    return f"{abs(value):.{decimals}f}°{positive if value >= 0 else negative}"


def wrap_longitude(lon: np.ndarray | float) -> np.ndarray:
    """Longitudes into [-180, 180)."""
    return (np.asarray(lon) + 180.0) % 360.0 - 180.0


def freeze_view(axes: Axes) -> tuple[tuple[float, float], tuple[float, float]]:
    """Fix the axes' current limits (so what is drawn next never widens the view) and return them.

    :param axes: the axes
    :return: ``(x0, x1), (y0, y1)``
    """
    (x0, x1), (y0, y1) = axes.get_xlim(), axes.get_ylim()
    axes.set_xlim(x0, x1)
    axes.set_ylim(y0, y1)
    return (x0, x1), (y0, y1)


def add_graticule(axes: Axes, frame: LocalFrame, shift: Any = (0.0, 0.0)) -> None:
    """Light lines of constant latitude and longitude over the axes' current view, labelled at its edge.

    :param axes: axes whose coordinates are env metres minus ``shift``; their limits are fixed first, so the lines
        never widen the view
    :param frame: the plan's frame
    :param shift: what the axes' coordinates subtract from env metres
    """
    shift = np.asarray(shift, dtype=np.float64)
    (x0, x1), (y0, y1) = freeze_view(axes)
    edge = np.linspace(0.0, 1.0, 25)
    border = np.concatenate(
        [
            np.stack([x0 + (x1 - x0) * edge, np.full_like(edge, y0)], axis=1),
            np.stack([x0 + (x1 - x0) * edge, np.full_like(edge, y1)], axis=1),
            np.stack([np.full_like(edge, x0), y0 + (y1 - y0) * edge], axis=1),
            np.stack([np.full_like(edge, x1), y0 + (y1 - y0) * edge], axis=1),
        ]
    )
    latlon = frame.to_latlon(border + shift)
    # Longitudes relative to the centre's, unwrapped, so a view across the antimeridian has one range.
    relative = wrap_longitude(latlon[:, 1] - frame.lon)
    spans = {"lat": (latlon[:, 0].min(), latlon[:, 0].max()), "lon": (relative.min(), relative.max())}
    style = {"color": GRATICULE_COLOUR, "lw": 0.6, "zorder": 0}
    label_style = {"fontsize": 6, "color": "0.45", "clip_on": True}
    for kind, (low, high) in spans.items():
        if kind == "lon" and high - low > 90.0:  # a view holding a pole: meridians would fan out from it
            continue
        step = next((s for s in DEGREE_STEPS if (high - low) / s <= MAX_LINES), None)
        if step is None or high <= low:
            continue
        # A parallel runs across the view's longitudes, a meridian across its latitudes.
        across = np.linspace(*spans["lon" if kind == "lat" else "lat"], 60)
        for value in np.arange(math.ceil(low / step) * step, high, step):
            if kind == "lat":
                line = np.stack([np.full_like(across, value), across + frame.lon], axis=1)
            else:
                line = np.stack([across, np.full_like(across, value + frame.lon)], axis=1)
            xy = frame.to_xy(line) - shift
            axes.plot(xy[:, 0], xy[:, 1], "-", **style)
            if kind == "lat":
                text = degree_label(value, step, "N", "S")
                inside = xy[(xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)]
                if len(inside):
                    axes.text(inside[0, 0], inside[0, 1], text, ha="left", va="bottom", **label_style)
            else:
                text = degree_label(float(wrap_longitude(value + frame.lon)), step, "E", "W")
                inside = xy[(xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)]
                if len(inside):
                    axes.text(inside[0, 0], inside[0, 1], text, ha="left", va="bottom", rotation=90, **label_style)


def add_map_furniture(axes: Axes, frame: LocalFrame, shift: Any = (0.0, 0.0)) -> None:
    """A scale bar (lower left) and a north arrow (upper left) pointing to true north where it stands.

    :param axes: axes with equal aspect whose coordinates are env metres minus ``shift``
    :param frame: the plan's frame
    :param shift: what the axes' coordinates subtract from env metres
    """
    shift = np.asarray(shift, dtype=np.float64)
    (x0, x1), (y0, y1) = freeze_view(axes)
    width, height = x1 - x0, y1 - y0
    length = nice_length(width / 4)
    bx, by = x0 + 0.05 * width, y0 + 0.05 * height
    axes.plot([bx, bx + length], [by, by], "-", color="black", lw=3, solid_capstyle="butt", zorder=6)
    axes.text(bx + length / 2, by + 0.015 * height, length_label(length), ha="center", va="bottom", fontsize=7)
    tail = np.array([x0 + 0.08 * width, y1 - 0.2 * height])
    tip = tail + frame.north(tail + shift) * 0.1 * min(width, height)
    axes.annotate(
        "N",
        xy=tuple(tip),
        xytext=tuple(tail),
        ha="center",
        va="top",
        fontsize=9,
        fontweight="bold",
        arrowprops={"arrowstyle": "-|>", "color": "black", "lw": 1.5},
        zorder=6,
    )


def route_map(instance: dict[str, np.ndarray], info: dict[str, Any], name: str, place: GeoPlace) -> Figure:
    """A data-collection plan on its map: :func:`armait_envs.plotting.plot_routes` in metres east and north of the
    depot, with the graticule, scale bar and north arrow.

    :param instance: the instance in env metres
    :param info: the episode's final ``info`` (``routes``, ``energy_wh``, ``uncollected``)
    :param name: the planner
    :param place: where the instance lies
    """
    from armait_envs.plotting import plot_routes  # lazy: keeps gymnasium (imported by envs) out of the CLI's start

    shift = np.asarray(place.frame.origin_xy, dtype=np.float64)
    local = {**instance, "depot_xy": instance["depot_xy"] - shift, "devices_xy": instance["devices_xy"] - shift}
    lat, lon = (float(v) for v in place.depot_latlon)
    title = (
        f"{name}: {info['energy_wh']:.2f} Wh, {info['uncollected']} uncollected\n"
        f"depot {abs(lat):.5f}°{'N' if lat >= 0 else 'S'} {abs(lon):.5f}°{'E' if lon >= 0 else 'W'}"
    )
    figure = plot_routes(local, info["routes"], title=title)
    axes = figure.axes[0]
    axes.set_xlabel("metres east of the depot")
    axes.set_ylabel("metres north of the depot")
    decorate(axes, place.frame, shift)
    return figure


def decorate(axes: Axes, frame: LocalFrame, shift: Any = (0.0, 0.0)) -> None:
    """The graticule, scale bar and north arrow of a map (:func:`add_graticule`, :func:`add_map_furniture`)."""
    add_graticule(axes, frame, shift)
    add_map_furniture(axes, frame, shift)
