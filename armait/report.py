"""The report of ``armait run``: the summary sentence, the comparison table, PNG plots, ``report.md`` and a
self-contained ``report.html``.

A report is a list of blocks (:class:`Block`) rendered twice, as Markdown and as HTML, so the two files cannot say
different things. Images are PNG files beside ``report.md`` and base64 ``data:`` URIs inside ``report.html``, which
therefore opens on its own (mailed, or copied out of the run folder).

The summary sentence is computed from the table's *formatted* cells, so every number it states can be recomputed
from the table a reader sees.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from armait.outputs import atomic_write_bytes
from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.mec import UavMecEnv

#: The learned planner's row name in every table (the name ``armait.pipeline`` gives it).
LEARNED = "mait+tgrpo"

#: Columns of the data-collection table: (row key, header, format), those of the env's result rows
#: (``armait_envs.contract.ArmaitEnv.result_row``): ``armait demo``'s columns plus invalid actions.
ROUTE_REPORT_COLUMNS = UavDataCollectionEnv.ROW_COLUMNS

#: Columns of the MEC table, those of the env's result rows.
MEC_REPORT_COLUMNS = UavMecEnv.ROW_COLUMNS

#: The classical baseline each scenario's summary is measured against first; data collection then names the best
#: of the other classical rows (the heuristics: savings, nearest, sweep, ...).
ROUTE_REFERENCE = "pyvrp"
MEC_REFERENCE = "greedy_move"


def route_report_row(name: str, infos: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean figures of a data-collection planner over episodes: the env's result row (invalid actions included)."""
    return UavDataCollectionEnv.result_row(name, infos, label="planner")


def format_cells(rows: list[dict[str, Any]], columns: Sequence[tuple[str, str, str]]) -> list[list[str]]:
    """The table's cells as shown: the planner name, then each column formatted."""
    return [[str(row["planner"]), *(fmt.format(row[key]) for key, _, fmt in columns)] for row in rows]


def percent_change(value: float, reference: float) -> float:
    """``value`` relative to ``reference`` in percent (positive: above it).

    :raises ValueError: when the reference is not positive, since no percentage of it means anything
    """
    if not reference > 0:
        raise ValueError(f"the reference energy must be positive, got {reference}")
    return 100.0 * (value - reference) / reference


def _relative(value: float, reference: float, name: str) -> str:
    """'12.3 % below greedy' (one decimal; 'above' for no change as well, so the sign reads back unambiguously)."""
    change = percent_change(value, reference)
    return f"{abs(change):.1f} % {'below' if change < 0 else 'above'} {name}"


def summary_sentence(
    header: Sequence[str], cells: list[list[str]], routing: bool, n_instances: int, learned_label: str
) -> str:
    """The report's first sentence, read from the table's formatted cells.

    Data collection: the learned planner's mean energy in Wh, its gap to PyVRP and to the best classical heuristic
    of the run (the lowest mean energy of the other rows), and its mean solve time. MEC: its mean episode UE energy
    in J against greedy_move and the best baseline of the run (where that is another), then against the others.

    :param header: the table's header ("planner", then one header per column).
    :param cells: the table's rows as formatted by :func:`format_cells`, the learned planner's among them.
    :param routing: True for the data-collection scenario.
    :param learned_label: how the learned planner was obtained, e.g. "shipped checkpoint dc50, augment search".
    """
    energy_col = header.index("energy (Wh)" if routing else "episode UE energy (J)")
    time_col = header.index("solve time (s)" if routing else "time (s)")
    by_name = {row[0]: row for row in cells}
    learned = by_name[LEARNED]
    energy = float(learned[energy_col])
    instances = f"{n_instances} held-out instance{'s' if n_instances != 1 else ''}"
    if routing:
        pyvrp = by_name[ROUTE_REFERENCE][energy_col]
        heuristics = [name for name in by_name if name not in (LEARNED, ROUTE_REFERENCE)]
        against = f"{_relative(energy, float(pyvrp), 'PyVRP')} ({pyvrp} Wh)"
        if heuristics:
            best = min(heuristics, key=lambda name: float(by_name[name][energy_col]))
            best_energy = by_name[best][energy_col]
            against += f" and {_relative(energy, float(best_energy), 'the best heuristic')}, {best} ({best_energy} Wh)"
        return (
            f"The learned planner (MAIT + T-GRPO, {learned_label}) uses {learned[energy_col]} Wh on average over "
            f"{instances}, {against}, in {learned[time_col]} s per instance."
        )
    others = [name for name in by_name if name not in (LEARNED, MEC_REFERENCE)]
    against = ", ".join(_relative(energy, float(by_name[name][energy_col]), name) for name in others)
    reference = float(by_name[MEC_REFERENCE][energy_col])
    # The claim that matters is against the strongest non-learned row (issue 36), which need not be the reference.
    best = min([MEC_REFERENCE, *others], key=lambda name: float(by_name[name][energy_col]))
    strongest = ""
    if best != MEC_REFERENCE:
        best_energy = by_name[best][energy_col]
        strongest = f" and {_relative(energy, float(best_energy), 'the best baseline')}, {best} ({best_energy} J)"
    return (
        f"The learned planner (MAIT + T-GRPO, {learned_label}) spends {learned[energy_col]} J of episode UE energy "
        f"on average over {instances}, {_relative(energy, reference, MEC_REFERENCE)} "
        f"({by_name[MEC_REFERENCE][energy_col]} J){strongest}; against the other baselines it is {against}; "
        f"in {learned[time_col]} s per episode."
    )


# -- plots --------------------------------------------------------------------------------------------------------


def _pyplot() -> Any:
    """pyplot on the Agg backend: the report renders files, never windows, and must work without a display."""
    # here, not above: matplotlib takes seconds, and importing a module must choose no backend
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(figure: Any, dpi: int = 100) -> bytes:
    """The figure as PNG bytes; closes it, since a run draws many."""
    plt = _pyplot()
    buffer = io.BytesIO()
    try:
        figure.savefig(buffer, format="png", dpi=dpi)
    finally:
        plt.close(figure)
    return buffer.getvalue()


def energy_bar_chart(names: Sequence[str], energies: Sequence[float], unit: str) -> bytes:
    """One bar per planner, the learned planner's highlighted, each labelled with its value.

    :param unit: the energy unit of the axis label ("Wh" or "J").
    """
    plt = _pyplot()
    figure, axes = plt.subplots(figsize=(6.4, 3.6))
    colours = ["tab:orange" if name == LEARNED else "tab:blue" for name in names]
    bars = axes.bar(list(names), list(energies), color=colours)
    axes.bar_label(bars, labels=[f"{value:.2f}" if unit == "Wh" else f"{value:.0f}" for value in energies])
    axes.set_ylabel(f"mean energy ({unit})")
    axes.set_title("energy per planner on the held-out instances")
    axes.margins(y=0.15)
    figure.tight_layout()
    return _png(figure)


def route_plot(instance: dict[str, np.ndarray], info: dict[str, Any], name: str) -> bytes:
    """A planner's routes on one instance (``armait_envs.plotting.plot_routes``), titled with its energy."""
    from armait_envs.plotting import plot_routes  # lazy: keeps matplotlib out of the CLI's start

    title = f"{name}: {info['energy_wh']:.2f} Wh, {info['uncollected']} uncollected"
    return _png(plot_routes(instance, info["routes"], title=title), dpi=80)


def geo_route_plot(instance: dict[str, np.ndarray], info: dict[str, Any], name: str, place: Any) -> bytes:
    """A planner's routes on a geographic instance, on its map (:func:`armait.geomap.route_map`: true scale, north
    arrow, graticule, no basemap)."""
    from armait.geomap import route_map  # lazy: keeps matplotlib out of the CLI's start

    return _png(route_map(instance, info, name, place), dpi=80)


def trajectory_plot(
    instance: dict[str, np.ndarray],
    path: np.ndarray,
    radius: float,
    area: np.ndarray,
    name: str,
    energy_j: float,
    frame: Any = None,
) -> bytes:
    """The UAVs' trajectories over the UE map of an MEC episode, their final coverage discs, the start marked.

    :param path: (T + 1, M, 2) UAV positions in metres, from the start through every slot.
    :param radius: the coverage radius in metres.
    :param area: the area's width and height in metres.
    :param frame: the :class:`armait.geo.LocalFrame` that places the area on the map (adds the scale bar, north arrow
        and graticule); ``None``: a metric map.
    """
    from armait_envs.plotting import plot_coverage  # lazy: keeps matplotlib out of the CLI's start

    figure = plot_coverage(
        instance["ue_xy"], path[-1], radius, area, title=f"{name}: {energy_j:.0f} J episode UE energy (o start, ^ end)"
    )
    axes = figure.axes[0]
    for k in range(path.shape[1]):
        axes.plot(path[:, k, 0], path[:, k, 1], "-", lw=1.0, color=f"C{k % 10}")
        axes.scatter([path[0, k, 0]], [path[0, k, 1]], marker="o", s=25, color=f"C{k % 10}", edgecolors="black")
    if frame is not None:
        from armait.geomap import decorate

        decorate(axes, frame)
    return _png(figure, dpi=80)


def read_monitor_episodes(run_folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """(cumulative timesteps, episode return) of every episode in a run's SB3 ``*.monitor.csv`` files, in the
    order they ended (the files of parallel envs interleave in wall time)."""
    episodes: list[tuple[float, float, float]] = []
    for path in sorted(run_folder.glob("*.monitor.csv")):
        with path.open() as stream:
            stream.readline()  # the '#{"t_start": ...}' comment line
            for row in csv.DictReader(stream):
                episodes.append((float(row["t"]), float(row["l"]), float(row["r"])))
    episodes.sort(key=lambda episode: episode[0])
    lengths = np.array([episode[1] for episode in episodes])
    returns = np.array([episode[2] for episode in episodes])
    return np.cumsum(lengths), returns


def learning_curve_plot(steps: np.ndarray, returns: np.ndarray) -> bytes:
    """Episode returns against training timesteps, with a moving mean over about a tenth of the episodes."""
    plt = _pyplot()
    figure, axes = plt.subplots(figsize=(6.4, 3.6))
    axes.plot(steps, returns, ".", ms=5, alpha=0.5, label="episode return")
    window = max(1, len(returns) // 10)
    if len(returns) >= window > 1:
        mean = np.convolve(returns, np.ones(window) / window, mode="valid")
        axes.plot(steps[window - 1 :], mean, "-", lw=1.5, label=f"mean of {window}")
    axes.set_xlabel("training timesteps")
    axes.set_ylabel("episode return")
    axes.set_title("T-GRPO learning curve")
    axes.legend(loc="lower right", fontsize=8)
    figure.tight_layout()
    return _png(figure)


# -- the plan's trace ---------------------------------------------------------------------------------------------


def _short(value: Any, limit: int = 160) -> str:
    text = value if isinstance(value, str) else json.dumps(value, default=str)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def trace_lines(trace: dict[str, Any]) -> list[str]:
    """One line per step of the planner's ``trace.json``: the step's name and its fields, each shortened.

    The trace's schema belongs to ``armait_rag``; unknown steps and fields are shown as they are rather than dropped.
    """
    lines = []
    for step in trace.get("steps", []):
        if not isinstance(step, dict):
            lines.append(_short(step))
            continue
        fields = "; ".join(f"{key}: {_short(value)}" for key, value in step.items() if key not in ("step", "round"))
        lines.append(f"{step.get('step', '?')} (round {step.get('round', '?')}): {fields}")
    return lines


# -- blocks and rendering -----------------------------------------------------------------------------------------


@dataclass
class Image:
    """A PNG of the report: written as ``name`` beside report.md, embedded in report.html.

    :param name: the file name, e.g. ``energy.png``.
    :param caption: one line under the image.
    :param png: the image's bytes.
    """

    name: str
    caption: str
    png: bytes


@dataclass
class Block:
    """One piece of a report: ``kind`` is h2, p, table, code, list (numbered) or images.

    :param text: the heading, paragraph or code.
    :param rows: a table's header then its rows, or a list's items (one-element rows).
    :param images: the images of an ``images`` block, shown side by side in HTML.
    """

    kind: str
    text: str = ""
    rows: list[list[str]] = field(default_factory=list)
    images: list[Image] = field(default_factory=list)


#: Characters that start Markdown links and images (``[text](url)``, ``![alt](url)``, which a renderer would fetch):
#: backslash-escaped in text from outside (a mission, an LLM's reply in the trace).
_MARKDOWN_LINKS = str.maketrans({"[": "\\[", "]": "\\]", "\\": "\\\\"})


def markdown_text(text: str) -> str:
    """``text`` as inert Markdown: HTML (``<script>``, ``<img onerror=...>``) as entities, link and image brackets
    escaped, and line breaks as spaces, so nothing from a mission or a trace becomes markup, a heading or a block
    of HTML. A renderer shows the same characters; report.html escapes the same text with :func:`html.escape`.

    :param text: a paragraph, heading, list item, caption or table cell
    """
    return html.escape(" ".join(text.split()), quote=False).translate(_MARKDOWN_LINKS)


def markdown_code(text: str) -> str:
    """``text`` as a fenced code block whose fence is longer than any run of backticks in it, so the text cannot
    close the block early and continue as Markdown."""
    longest = max((len(run) for run in re.findall(r"`+", text)), default=0)
    fence = "`" * max(3, longest + 1)
    return f"{fence}\n{text.rstrip()}\n{fence}"


def markdown_table(rows: list[list[str]]) -> str:
    """A Markdown table of a header row and data rows; '|' inside a cell is escaped, and each cell is inert text
    (:func:`markdown_text`)."""
    escaped = [[markdown_text(cell).replace("|", "\\|") for cell in row] for row in rows]
    lines = ["| " + " | ".join(escaped[0]) + " |", "|" + "---|" * len(escaped[0])]
    lines += ["| " + " | ".join(row) + " |" for row in escaped[1:]]
    return "\n".join(lines)


def render_markdown(title: str, blocks: list[Block]) -> str:
    """The report as Markdown; images are relative links to their PNG files."""
    text = markdown_text  # every text of a block is inert: report.html escapes the same text
    parts = [f"# {text(title)}"]
    for block in blocks:
        if block.kind == "h2":
            parts.append(f"## {text(block.text)}")
        elif block.kind == "p":
            parts.append(text(block.text))
        elif block.kind == "table":
            parts.append(markdown_table(block.rows))
        elif block.kind == "code":
            parts.append(markdown_code(block.text))
        elif block.kind == "list":
            parts.append("\n".join(f"{k}. {text(row[0])}" for k, row in enumerate(block.rows, start=1)))
        elif block.kind == "images":
            parts.append(
                "\n\n".join(
                    f"![{text(image.caption)}]({image.name})\n\n*{text(image.caption)}*" for image in block.images
                )
            )
        else:
            raise ValueError(f"unknown block kind {block.kind!r}")
    return "\n\n".join(parts) + "\n"


HTML_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 72rem; margin: 2rem auto; padding: 0 1rem; color: #222; }
p.summary { font-size: 1.15rem; background: #f3f6fa; border-left: 4px solid #2a6fb0; padding: 0.8rem 1rem; }
table { border-collapse: collapse; margin: 1rem 0; }
th, td { border: 1px solid #ccc; padding: 0.3rem 0.6rem; text-align: right; }
th:first-child, td:first-child { text-align: left; }
pre { background: #f6f6f6; padding: 0.8rem; overflow-x: auto; font-size: 0.85rem; }
ol.trace { font-size: 0.85rem; }
div.images { display: flex; flex-wrap: wrap; gap: 1rem; }
figure { margin: 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85rem; color: #555; }
"""


def data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def render_html(title: str, blocks: list[Block]) -> str:
    """The report as one HTML file: inline style, images as ``data:`` URIs, no external reference of any kind."""
    esc = html.escape
    parts = [f"<h1>{esc(title)}</h1>"]
    for index, block in enumerate(blocks):
        if block.kind == "h2":
            parts.append(f"<h2>{esc(block.text)}</h2>")
        elif block.kind == "p":
            css = ' class="summary"' if index == 0 else ""
            parts.append(f"<p{css}>{esc(block.text)}</p>")
        elif block.kind == "table":
            head = "".join(f"<th>{esc(cell)}</th>" for cell in block.rows[0])
            body = "".join(
                "<tr>" + "".join(f"<td>{esc(cell)}</td>" for cell in row) + "</tr>" for row in block.rows[1:]
            )
            parts.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif block.kind == "code":
            parts.append(f"<pre>{esc(block.text.rstrip())}</pre>")
        elif block.kind == "list":
            parts.append('<ol class="trace">' + "".join(f"<li>{esc(row[0])}</li>" for row in block.rows) + "</ol>")
        elif block.kind == "images":
            figures = "".join(
                f'<figure><img src="{data_uri(image.png)}" alt="{esc(image.caption)}">'
                f"<figcaption>{esc(image.caption)}</figcaption></figure>"
                for image in block.images
            )
            parts.append(f'<div class="images">{figures}</div>')
        else:
            raise ValueError(f"unknown block kind {block.kind!r}")
    body = "\n".join(parts)
    return (
        f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n<title>{esc(title)}</title>\n'
        f"<style>{HTML_STYLE}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n"
    )


def publish(path: Path, payload: bytes) -> Path:
    """Write ``path`` atomically; return it."""
    atomic_write_bytes(path, payload)
    return path


def write_report(out: Path, title: str, blocks: list[Block]) -> list[Path]:
    """Write every image, then ``report.md``, then ``report.html`` into ``out``, each atomically; return the paths.

    The reports come last so that no report names an image that is not yet there.
    """
    written = [publish(out / image.name, image.png) for block in blocks for image in block.images]
    written.append(publish(out / "report.md", render_markdown(title, blocks).encode()))
    written.append(publish(out / "report.html", render_html(title, blocks).encode()))
    return written
