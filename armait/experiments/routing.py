"""Case 2 (WPT-assisted data collection) experiments: Table V and the storage-capacity figure.

**Table V** (``armait reproduce table5``): GNN, GPN, ATOM and MAIT as the policy's encoder, each trained by the same
T-GRPO recipe machinery (:class:`armait.recipes.Recipe`, :func:`armait.training.train_planner`) with the same
env-step budget and seeds, then evaluated by greedy decoding on the same held-out instances at the target N, with
PyVRP, sweep and greedy4 (four interleaved nearest-neighbour tours) as absolute anchors. Only the encoder differs
between the methods:

- ``GNN``: the k-nearest-neighbour message-passing encoder (``encoder="gnn"``);
- ``GPN``: the graph pointer network's recurrent encoder, an LSTM over the devices in scan order
  (``encoder="pointer"``) with the shared pointer decoder;
- ``ATOM``: the edge-aware graph Transformer of :mod:`armait_policies.graph_transformer` (``encoder="atom"``);
- ``MAIT``: the attention + Mamba-2 hybrid at the paper's Case 2 share of 30 % attention layers.

Everything else is the CPU-sized policy of :data:`armait.recipes.CPU_POLICY` (d = 128, one decoder layer, the
sequential construction mode); ``--paper-scale`` uses the paper's 15 layers and G = 8 at N = 500. Training at N = 500
does not fit a 2-core CPU, so the quick and default budgets train at a smaller N (20 and 200) and evaluate both there
(the encoders in distribution) and at N = 500 (how they generalise; the encoders' weights do not depend on N); the
result files say so. The shipped checkpoint that serves each size is evaluated as a reference row (it was trained far
longer, so it is not part of the equal-budget comparison).

**Storage figure** (``armait reproduce storage``): the same trained planners (the Table V training units, run first
when missing) and anchors on the same N = 500 instances, with the UAV storage swept over the paper's 340-512 MB and
over a lower range where storage binds. That range starts at 110 MB: the instances hold about 425 MB of data and four
tours carry 4 x 110 = 440 MB, so below about 107 MB some devices cannot be collected by anyone. For each plan the
result records how much of the storage and of the battery its fullest route used, which shows which limit binds.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from armait.checkpoint_io import read_checkpoint, shipped_digests
from armait.checkpoints import checkpoint_for, load_planner
from armait.evaluation import HELD_OUT_SEED, held_out_instances, held_out_seeds, plan_figures
from armait.experiments.budgets import RoutingBudget, budgets_of
from armait.experiments.engines import Unit
from armait.experiments.framework import (
    Experiment,
    figure_png,
    format_mean_std,
    gpus_for,
    mean_std,
    read_unit,
    report_header,
)
from armait.outputs import atomic_write_bytes
from armait.planner import LearnedPlanner, trained_max_devices
from armait.recipes import Recipe, data_collection_policy
from armait.resumable import canonical, first_difference
from armait.training import train_planner
from armait_envs.contract import evaluate
from armait_envs.data_collection import WH_PER_J, UavDataCollectionEnv
from armait_envs.solvers import make_solvers

#: Paper Table V (N = 500, M = 4, 150 MB, 2550 mAh): energy (Wh) and inference time (s) per method.
PAPER_TABLE5: dict[str, tuple[float, float]] = {
    "GNN": (292.86, 2.42),
    "GPN": (278.88, 1.67),
    "ATOM": (260.64, 2.86),
    "MAIT": (249.57, 1.53),
}
#: Each method's encoder arguments (``MaitPolicy`` keyword arguments over the base policy).
METHODS: dict[str, dict[str, Any]] = {
    "GNN": {"encoder": "gnn"},
    "GPN": {"encoder": "pointer"},
    "ATOM": {"encoder": "atom"},
    "MAIT": {"encoder": "mait", "attention_ratio": 0.3},
}
ANCHORS = ("pyvrp", "sweep", "greedy4")
REFERENCE = "MAIT-shipped"
N_UAVS = 4
#: A curve whose energies change by less than this share over the paper's storage range is called flat.
FLAT = 0.01
#: A limit of which the fullest route uses at least this share is said to bind.
BINDING = 0.95

#: Per mode: the training size and budget, the evaluation size and instances, the anchors' search time, and the
#: rough costs the time estimate uses (``budgets.routing`` of ``armait/configuration.yml``).
BUDGETS: dict[str, RoutingBudget] = budgets_of("routing", RoutingBudget)


# ---------------------------------------------------------------------------------------------------- settings
def recipe_for(method: str, budget: dict[str, Any]) -> Recipe:
    """The :class:`armait.recipes.Recipe` that trains ``method``: the shipped recipes' defaults with the method's
    encoder, the budget's depth, N and group layout.

    :param method: a key of :data:`METHODS`
    :param budget: the mode's budget
    """
    policy = {**data_collection_policy(budget["architecture"]), "n_layers": budget["n_layers"], **METHODS[method]}
    return Recipe(
        f"table5-{method}",
        {"n_devices": budget["train_n"], "n_uavs": N_UAVS},
        group_size=budget["group_size"],
        n_groups=budget["n_groups"],
        policy_kwargs=policy,
        n_validation=budget["n_validation"],
    )


def settings(mode: str) -> dict[str, Any]:
    """The budget and every hyperparameter of a mode (shared by Table V and the storage figure).

    :param mode: one of :data:`armait.experiments.framework.MODES`
    """
    budget = BUDGETS[mode].as_dict()
    return {
        "mode": mode,
        "budget": budget,
        "recipes": {method: recipe_for(method, budget).to_dict() for method in METHODS},
        "tgrpo": {method: recipe_for(method, budget).tgrpo_arguments() for method in METHODS},
        "eval_env": {"n_devices": budget["eval_n"], "n_uavs": N_UAVS},
        # the training size shows the encoders in distribution, the paper's size how they generalise
        "eval_sizes": sorted({budget["train_n"], budget["eval_n"]}),
        "held_out_seeds": held_out_seeds(budget["n_instances"]),
        "decoding": "greedy, 1 torch thread",
        "note": (
            f"trained at N = {budget['train_n']}, evaluated at N = {budget['eval_n']}"
            if budget["train_n"] != budget["eval_n"]
            else f"trained and evaluated at N = {budget['eval_n']}"
        ),
    }


# ---------------------------------------------------------------------------------------------------- work
def instances(n_devices: int, count: int) -> list[dict[str, np.ndarray]]:
    """The first ``count`` held-out instances of ``n_devices`` devices.

    :param n_devices: N
    :param count: how many
    """
    env = UavDataCollectionEnv(n_devices=n_devices, n_uavs=N_UAVS)
    return held_out_instances(env, count)


def scores(planner: Any, env_kwargs: dict[str, Any], count: int) -> list[dict[str, Any]]:
    """Every plan's figures on the held-out instances, scored by the env: :func:`armait.evaluation.plan_figures` plus
    the share of the storage and of the battery the fullest route used (1.0: that limit binds).

    :param planner: a route planner (``evaluate(env, instance, seed)``)
    :param env_kwargs: the scoring env's arguments
    :param count: held-out instances
    """
    env = UavDataCollectionEnv(**env_kwargs)
    _, infos = evaluate(planner, env, instances(int(env_kwargs["n_devices"]), count), "planner", seed=0)
    rows = []
    for info in infos:
        used = [k for k, route in enumerate(info["routes"]) if route]
        storage = float(env.config["storage_mb"])
        rows.append(
            {
                **plan_figures(info),
                "cost_wh": float(info["energy_wh"] + info["penalty_j"] * WH_PER_J),
                "storage_use": max((1 - info["storage_left_mb"][k] / storage for k in used), default=0.0),
                "battery_use": max((1 - info["battery_left_j"][k] / env.battery_j for k in used), default=0.0),
            }
        )
    return rows


def train(
    recipe_dict: dict[str, Any], seed: int, budget: dict[str, Any], run_dir: Path, weights: Path, device: str
) -> dict[str, Any]:
    """Train one method and seed with :func:`armait.training.train_planner` (resumable by chunk), and keep the final
    ``planner.pt`` as ``weights`` (beside the unit's file, so the evaluations need nothing from the training run).

    :param recipe_dict: the method's recipe (:meth:`armait.recipes.Recipe.to_dict`)
    :param seed: the training seed
    :param budget: the mode's budget
    :param run_dir: the training run's folder
    :param weights: where the final weights go
    :param device: the torch device it trains on
    """
    state = train_planner(
        Recipe(**recipe_dict),
        run_dir,
        budget["timesteps"],
        seed,
        budget["chunk"],
        budget["validation_pyvrp_s"],
        device=device,
    )
    atomic_write_bytes(weights, (run_dir / "planner.pt").read_bytes())
    curve = [{key: point[key] for key in ("timesteps", "wall_s", "energy_gap")} for point in state["curve"]]
    # the evaluations check that the .pt beside the unit holds these weights, not another checkpoint copied there
    sha256 = read_checkpoint(weights)["weights_sha256"]
    return {"timesteps": state["timesteps"], "train_wall_s": state["wall_s"], "curve": curve, "weights_sha256": sha256}


def check_unit_weights(
    weights: Path, payload: dict[str, Any], trained: Path | None, recipe: dict[str, Any] | None, seed: int | None
) -> None:
    """Refuse a training unit's ``.pt`` that holds other weights than the unit trained: its recipe, seed and
    architecture must be the unit's, and its weights those whose SHA-256 the unit's file records (units written
    before they recorded one are checked by recipe, seed and architecture only).

    :param weights: the ``.pt`` file
    :param payload: its contents (:func:`armait.checkpoint_io.read_checkpoint`)
    :param trained: the training unit's JSON file, or ``None``
    :param recipe: the unit's recipe (:meth:`armait.recipes.Recipe.to_dict`), or ``None``
    :param seed: the unit's training seed, or ``None``
    :raises ValueError: naming the file and what differs
    """
    remedy = f"remove it (and {trained.name if trained else 'its training unit'}) to train the unit again"
    metadata = payload["metadata"]
    expected = {}
    if recipe is not None:
        expected["recipe"] = recipe["name"]
    if seed is not None:
        expected["seed"] = seed
    for key, value in expected.items():
        if metadata.get(key) != value:
            raise ValueError(
                f"{weights} holds the weights of another checkpoint ({key} {metadata.get(key)!r}, the unit's is "
                f"{value!r}); {remedy}"
            )
    if recipe is not None:
        found = first_difference(canonical(payload["policy_kwargs"]), canonical(recipe["policy_kwargs"]))
        if found is not None:
            raise ValueError(
                f"{weights} holds a planner of another architecture than its unit (policy_kwargs {found[0]} is "
                f"{found[1]!r}, the unit's is {found[2]!r}); {remedy}"
            )
    recorded = read_unit(trained)["result"].get("weights_sha256") if trained is not None else None
    if recorded is not None and payload.get("weights_sha256") != recorded:
        raise ValueError(f"{weights} holds other weights than its training unit {trained} recorded; {remedy}")


def evaluate_learned(
    weights: Path,
    env_kwargs: dict[str, Any],
    count: int,
    trained: Path | None = None,
    recipe: dict[str, Any] | None = None,
    seed: int | None = None,
) -> dict[str, Any]:
    """Greedy plans of a training unit's final weights, rebuilt with the target N's token slots.

    :param weights: the training unit's ``.pt`` file
    :param env_kwargs: the scoring env's arguments
    :param count: held-out instances
    :param trained: the training unit's JSON file (the SHA-256 of its weights), checked by :func:`check_unit_weights`
    :param recipe: the training unit's recipe, checked likewise
    :param seed: its training seed, checked likewise
    :raises ValueError: naming ``weights`` when it holds another checkpoint's weights
    """
    payload = read_checkpoint(weights)
    check_unit_weights(weights, payload, trained, recipe, seed)
    n = int(env_kwargs["n_devices"])
    slots = n if n > trained_max_devices(payload) else None
    planner = LearnedPlanner.from_payload(payload, "greedy", max_devices=slots)
    return {"plans": scores(planner, env_kwargs, count)}


def shipped_file(n_devices: int) -> dict[str, str]:
    """Name and SHA-256 of the shipped checkpoint that serves ``n_devices``: a reference unit's config, so a unit
    written with another checkpoint is refused on resume instead of standing as the new one's result."""
    name = checkpoint_for(n_devices).name
    return {"checkpoint": name, "sha256": shipped_digests()[name]}


def evaluate_shipped(env_kwargs: dict[str, Any], count: int) -> dict[str, Any]:
    """Greedy plans of the shipped checkpoint that serves the target N (the reference row).

    :param env_kwargs: the scoring env's arguments
    :param count: held-out instances
    """
    n = int(env_kwargs["n_devices"])
    path = checkpoint_for(n)
    return {"checkpoint": path.name, "plans": scores(load_planner(path, "greedy", n_devices=n), env_kwargs, count)}


def evaluate_anchor(name: str, pyvrp_s: float, env_kwargs: dict[str, Any], count: int) -> dict[str, Any]:
    """Plans of one classical solver (:func:`armait_envs.solvers.make_solvers`).

    :param name: ``pyvrp``, ``sweep`` or ``greedy4``
    :param pyvrp_s: PyVRP's search time per instance
    :param env_kwargs: the scoring env's arguments
    :param count: held-out instances
    """
    return {"plans": scores(make_solvers(pyvrp_s)[name], env_kwargs, count)}


def train_units(settings: dict[str, Any], seeds: list[int]) -> list[Unit]:
    """The training units of every method and seed (shared by Table V and the storage figure).

    :param settings: :func:`settings` of the mode, with ``runs_folder`` and ``units_folder``
    :param seeds: the training seeds
    """
    budget, mode = settings["budget"], settings["mode"]
    runs = Path(settings["runs_folder"]) / f"table5-{mode}"
    estimate = budget["timesteps"] / budget["steps_per_s"] + budget["n_validation"] * budget["validation_pyvrp_s"]
    units = []
    for method in METHODS:
        for seed in seeds:
            recipe = settings["recipes"][method]
            config = {"recipe": recipe, "seed": seed, **{k: budget[k] for k in ("timesteps", "chunk")}}
            config["validation_pyvrp_s"] = budget["validation_pyvrp_s"]
            stem = training_unit(mode, method, seed)
            weights = f"{stem}.pt"
            run_dir, weights_path = runs / f"{method}-s{seed}", units_folder(settings) / weights
            run = partial(train, recipe, seed, budget, run_dir, weights_path, settings["device"])
            units.append(Unit(f"{stem}.json", config, run, estimate, (weights,), gpus=gpus_for(settings["device"])))
    return units


def training_unit(mode: str, method: str, seed: int) -> str:
    """A training unit's files without their suffix (``.json``: the result, ``.pt``: the final weights), relative to
    the units folder."""
    return f"table5-{mode}/train/{method}-s{seed}"


def units_folder(settings: dict[str, Any]) -> Path:
    return Path(settings["units_folder"])


def evaluation_units(
    settings: dict[str, Any], seeds: list[int], env_kwargs: dict[str, Any], count: int, pyvrp_s: float, where: str
) -> list[Unit]:
    """The evaluation units of every trained method and seed and every anchor under one env configuration.

    :param settings: :func:`settings` of the mode, with ``runs_folder`` and ``units_folder``
    :param seeds: the training seeds
    :param env_kwargs: the scoring env's arguments
    :param count: held-out instances
    :param pyvrp_s: PyVRP's search time per instance
    :param where: the units' folder and file suffix (``table5-quick/eval/{name}.json``)
    """
    budget, mode = settings["budget"], settings["mode"]
    decode = count * budget["decode_s"]
    base = {"env": env_kwargs, "instances": count, "held_out_seed": HELD_OUT_SEED}
    units = []
    for method in METHODS:
        for seed in seeds:
            trained = training_unit(mode, method, seed)
            folder = units_folder(settings)
            run = partial(
                evaluate_learned,
                folder / f"{trained}.pt",
                env_kwargs,
                count,
                trained=folder / f"{trained}.json",
                recipe=settings["recipes"][method],
                seed=seed,
            )
            config = {**base, "method": method, "seed": seed, "trained": trained}
            units.append(Unit(where.format(name=f"{method}-s{seed}"), config, run, decode, needs=(f"{trained}.json",)))
    for name in ANCHORS:
        run = partial(evaluate_anchor, name, pyvrp_s, env_kwargs, count)
        config = {**base, "solver": name, "pyvrp_s": pyvrp_s}
        units.append(Unit(where.format(name=name), config, run, count * (pyvrp_s if name == "pyvrp" else 0.2)))
    return units


def table5_units(settings: dict[str, Any], seeds: list[int]) -> list[Unit]:
    """Training, then at each evaluation size the learned planners, the anchors and the shipped reference.

    :param settings: :func:`settings` of the mode, with ``runs_folder`` and ``units_folder``
    :param seeds: the training seeds
    """
    budget, mode = settings["budget"], settings["mode"]
    count = budget["n_instances"]
    units = train_units(settings, seeds)
    for n in settings["eval_sizes"]:
        env_kwargs = {**settings["eval_env"], "n_devices": n}
        where = table5_folder(mode, n)
        units += evaluation_units(settings, seeds, env_kwargs, count, budget["pyvrp_s"], where)
        reference = partial(evaluate_shipped, env_kwargs, count)
        config = {"env": env_kwargs, "instances": count, "held_out_seed": HELD_OUT_SEED, "shipped": shipped_file(n)}
        units.append(Unit(where.format(name=REFERENCE), config, reference, count * budget["decode_s"]))
    return units


def table5_folder(mode: str, n_devices: int) -> str:
    """The Table V evaluation units at one size (a format string of the unit name)."""
    return f"table5-{mode}/eval/N{n_devices}/{{name}}.json"


def storage_env(settings: dict[str, Any], storage_mb: float) -> dict[str, Any]:
    return {**settings["eval_env"], "storage_mb": storage_mb}


def storage_points(settings: dict[str, Any]) -> list[tuple[str, float]]:
    """(range name, MB) of every storage value the sweep visits."""
    budget = settings["budget"]
    return [("paper", mb) for mb in budget["storage_paper_mb"]] + [
        ("binding", mb) for mb in budget["storage_binding_mb"]
    ]


def storage_units(settings: dict[str, Any], seeds: list[int]) -> list[Unit]:
    """The Table V training units (skipped when done), then every method and anchor at every storage value.

    :param settings: :func:`settings` of the mode, with ``runs_folder`` and ``units_folder``
    :param seeds: the training seeds
    """
    budget, mode = settings["budget"], settings["mode"]
    count, pyvrp_s = budget["storage_instances"], budget["storage_pyvrp_s"]
    units = train_units(settings, seeds)
    for _, mb in storage_points(settings):
        where = f"storage-{mode}/eval/{{name}}-{mb:g}MB.json"
        units += evaluation_units(settings, seeds, storage_env(settings, mb), count, pyvrp_s, where)
    return units


# ---------------------------------------------------------------------------------------------------- summaries
def plan_mean(plans: list[dict[str, Any]], key: str) -> float:
    return float(np.mean([plan[key] for plan in plans]))


def gaps(plans: list[dict[str, Any]], reference: list[dict[str, Any]]) -> float:
    """Mean gap of the plans' cost (energy + uncollected penalty, the env's objective) to the reference plans of the
    same instances: a plan that leaves devices uncollected saves their energy but pays the penalty."""
    return float(np.mean([p["cost_wh"] / r["cost_wh"] - 1.0 for p, r in zip(plans, reference, strict=True)]))


def method_row(name: str, per_seed: list[dict[str, Any]], reference: list[dict[str, Any]]) -> dict[str, Any]:
    """One row: mean +- std over seeds of each seed's mean over the instances.

    :param name: the row's method
    :param per_seed: the evaluation unit of each seed (one for an anchor)
    :param reference: PyVRP's plans of the same instances
    """
    return {
        "method": name,
        "energy_wh": mean_std([plan_mean(run["plans"], "energy_wh") for run in per_seed]),
        "cost_wh": mean_std([plan_mean(run["plans"], "cost_wh") for run in per_seed]),
        "gap_to_pyvrp": mean_std([gaps(run["plans"], reference) for run in per_seed]),
        "inference_s": mean_std([plan_mean(run["plans"], "solve_time_s") for run in per_seed]),
        "uncollected": float(np.mean([plan_mean(run["plans"], "uncollected") for run in per_seed])),
        "invalid_actions": float(np.mean([plan_mean(run["plans"], "invalid_actions") for run in per_seed])),
        "storage_use": float(np.mean([plan_mean(run["plans"], "storage_use") for run in per_seed])),
        "battery_use": float(np.mean([plan_mean(run["plans"], "battery_use") for run in per_seed])),
        "n_routes": float(np.mean([plan_mean(run["plans"], "n_routes") for run in per_seed])),
    }


def seeds_of(results: dict[str, dict[str, Any]], mode: str) -> list[int]:
    prefix = f"table5-{mode}/train/{next(iter(METHODS))}-s"
    return sorted(int(path[len(prefix) : -len(".json")]) for path in results if path.startswith(prefix))


def rows_at(
    results: dict[str, dict[str, Any]], where: str, seeds: list[int], mode: str
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The learned rows (with training figures) and the anchor rows of one evaluation folder."""
    reference = results[where.format(name="pyvrp")]["plans"]
    learned = []
    for method in METHODS:
        row = method_row(method, [results[where.format(name=f"{method}-s{seed}")] for seed in seeds], reference)
        trained = [results[f"{training_unit(mode, method, seed)}.json"] for seed in seeds]
        row["train_wall_s"] = mean_std([run["train_wall_s"] for run in trained])
        row["train_timesteps"] = int(trained[0]["timesteps"])
        row["final_validation_gap"] = mean_std([run["curve"][-1]["energy_gap"] for run in trained])
        learned.append(row)
    anchors = [method_row(name, [results[where.format(name=name)]], reference) for name in ANCHORS]
    return learned, anchors


def ordering(rows: list[dict[str, Any]]) -> list[str]:
    """Method names, least cost (energy + uncollected penalty) first; with every device collected that is energy."""
    return [row["method"] for row in sorted(rows, key=lambda row: row["cost_wh"]["mean"])]


def summarise_table5(settings: dict[str, Any], results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """One table per evaluation size: the learned rows, the anchors, the shipped reference and the ordering."""
    mode = settings["mode"]
    paper_order = sorted(PAPER_TABLE5, key=lambda name: PAPER_TABLE5[name][0])
    sizes = []
    for n in settings["eval_sizes"]:
        where = table5_folder(mode, n)
        learned, anchors = rows_at(results, where, seeds_of(results, mode), mode)
        shipped = results[where.format(name=REFERENCE)]
        reference = method_row(REFERENCE, [shipped], results[where.format(name="pyvrp")]["plans"])
        reference["checkpoint"] = shipped["checkpoint"]
        ours = ordering(learned)
        ranked = {"paper": paper_order, "ours": ours, "agrees": ours == paper_order}
        sizes.append({"n_devices": n, "rows": learned, "anchors": anchors, "reference": reference, "ordering": ranked})
    paper = {name: {"energy_wh": energy, "inference_s": time_s} for name, (energy, time_s) in PAPER_TABLE5.items()}
    return {"paper": paper, "sizes": sizes}


def header(summary: dict[str, Any]) -> list[str]:
    """The lines every Case 2 report starts with: command, budget, machine, wall time."""
    settings, budget = summary["settings"], summary["settings"]["budget"]
    return report_header(
        summary,
        f"{settings['note']}; seeds {summary['seeds']}; {budget['timesteps']:,} env steps per method and seed "
        f"(T-GRPO, G = {budget['group_size']}, {budget['n_groups']} instances per round, {budget['n_layers']} encoder "
        "layers, d = 128); greedy decoding",
    )


def markdown_table5(summary: dict[str, Any]) -> str:
    budget, paper = summary["settings"]["budget"], summary["paper"]
    lines = header(summary) + [
        f"{budget['n_instances']} held-out instances per size, M = {N_UAVS}, 150 MB, 2550 mAh, scored by the env. Mean "
        "+- std over seeds. The gap is that of the cost (energy + the env's penalty per uncollected device) to PyVRP "
        f"({budget['pyvrp_s']:g} s), and the ordering ranks that cost: a plan that leaves devices uncollected saves "
        "their energy, so its energy alone is not comparable. The paper's numbers are for N = 500.",
        "",
    ]
    for size in summary["sizes"]:
        n = size["n_devices"]
        role = "the training size" if n == budget["train_n"] else "the paper's size"
        lines += [
            f"## N = {n} ({role})",
            "",
            "| method | energy (Wh) | paper (Wh) | uncollected | gap to PyVRP | inference (s) | paper (s) | "
            f"training (s) | validation gap at N = {budget['train_n']} |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for row in size["rows"]:
            lines.append(
                f"| {row['method']} | {format_mean_std(row['energy_wh'])} | {paper[row['method']]['energy_wh']:.2f} | "
                f"{row['uncollected']:.1f} | {format_mean_std(row['gap_to_pyvrp'], 1, percent=True)} | "
                f"{format_mean_std(row['inference_s'])} | {paper[row['method']]['inference_s']:.2f} | "
                f"{row['train_wall_s']['mean']:.0f} | {format_mean_std(row['final_validation_gap'], 1, percent=True)} |"
            )
        reference = size["reference"]
        for row in [*size["anchors"], reference]:
            name = row["method"]
            if row is reference:
                name = f"{REFERENCE} ({reference['checkpoint']}, longer training: not an equal budget)"
            lines.append(
                f"| {name} | {row['energy_wh']['mean']:.2f} | - | {row['uncollected']:.1f} | "
                f"{100 * row['gap_to_pyvrp']['mean']:+.1f} % | {row['inference_s']['mean']:.2f} | - | - | - |"
            )
        order = size["ordering"]
        verdict = "agrees with" if order["agrees"] else "**differs from**"
        lines += [
            "",
            f"Ordering by cost (least first): ours {' < '.join(order['ours'])}; the paper's "
            f"{' < '.join(order['paper'])}. Ours {verdict} the paper's.",
            "",
        ]
    return "\n".join(lines)


def plot_table5(summary: dict[str, Any]) -> bytes:
    import matplotlib  # here, not above: importing a module must choose no backend

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    sizes = summary["sizes"]
    figure, axes = plt.subplots(1, len(sizes) + 1, figsize=(5 * (len(sizes) + 1), 3.8), squeeze=False)
    names = list(METHODS)
    x = np.arange(len(names))
    for axis, size in zip(axes[0], sizes, strict=False):
        rows = size["rows"]
        axis.bar(x, [r["cost_wh"]["mean"] for r in rows], yerr=[r["cost_wh"]["std"] for r in rows], capsize=4)
        for row, style in zip(size["anchors"], ("-", "--", ":"), strict=True):
            axis.axhline(row["cost_wh"]["mean"], color="k", linestyle=style, label=row["method"])
        axis.set_xticks(x, names)
        axis.set_ylabel("energy + uncollected penalty (Wh)")
        axis.set_title(f"N = {size['n_devices']}")
        axis.legend(fontsize=8)
    timing = axes[0][-1]
    rows = sizes[-1]["rows"]
    timing.bar(x, [r["inference_s"]["mean"] for r in rows], yerr=[r["inference_s"]["std"] for r in rows], capsize=4)
    timing.set_xticks(x, names)
    timing.set_ylabel(f"greedy inference per instance at N = {sizes[-1]['n_devices']} (s)")
    figure.suptitle(f"Table V, {summary['settings']['note']}")
    return figure_png(figure)


def summarise_storage(settings: dict[str, Any], results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    mode = settings["mode"]
    seeds = seeds_of(results, mode)
    points = []
    for range_name, mb in storage_points(settings):
        where = f"storage-{mode}/eval/{{name}}-{mb:g}MB.json"
        learned, anchors = rows_at(results, where, seeds, mode)
        points.append({"range": range_name, "storage_mb": mb, "rows": learned + anchors})
    paper = [point for point in points if point["range"] == "paper"]
    spread = {
        name: max(abs(p["rows"][k]["energy_wh"]["mean"] / paper[0]["rows"][k]["energy_wh"]["mean"] - 1) for p in paper)
        for k, name in enumerate([*METHODS, *ANCHORS])
    }
    pyvrp = [p["rows"][len(METHODS) + ANCHORS.index("pyvrp")] for p in paper]
    use = {limit: float(np.mean([row[f"{limit}_use"] for row in pyvrp])) for limit in ("storage", "battery")}
    return {
        "points": points,
        "paper_range_spread": spread,
        "flat_in_paper_range": max(spread.values()) < FLAT,
        "paper_range_pyvrp_use": use,
    }


def binding_statement(use: dict[str, float]) -> str:
    """What the shares of storage and battery used by the fullest route say about which limit shapes the plans."""
    tighter = max(use, key=use.get)
    if use["storage"] >= BINDING:
        return f"storage binds (>= {100 * BINDING:.0f} % used), so its size shapes the plans."
    return (
        f"storage does not bind (less than {100 * BINDING:.0f} % used), so more of it cannot change the plans; the "
        f"{tighter} is the tighter limit."
    )


def markdown_storage(summary: dict[str, Any]) -> str:
    budget = summary["settings"]["budget"]
    names = [*METHODS, *ANCHORS]
    lines = header(summary) + [
        f"{budget['storage_instances']} held-out instances at N = {budget['eval_n']}, M = {N_UAVS}, 2550 mAh; PyVRP "
        f"{budget['storage_pyvrp_s']:g} s. Energy in Wh (learned: mean +- std over seeds); "
        "`(u)` = devices left uncollected per instance, where any.",
        "",
        "| range | storage (MB) | " + " | ".join(names) + " | PyVRP storage use | PyVRP battery use |",
        "|---|---|" + "---|" * (len(names) + 2),
    ]
    for point in summary["points"]:
        cells = []
        for row in point["rows"]:
            learned = row["method"] in METHODS
            cell = format_mean_std(row["energy_wh"], 1) if learned else f"{row['energy_wh']['mean']:.1f}"
            cells.append(cell + (f" ({row['uncollected']:.1f})" if row["uncollected"] else ""))
        pyvrp = point["rows"][names.index("pyvrp")]
        lines.append(
            f"| {point['range']} | {point['storage_mb']:g} | " + " | ".join(cells) + f" | "
            f"{100 * pyvrp['storage_use']:.0f} % | {100 * pyvrp['battery_use']:.0f} % |"
        )
    spread, use = summary["paper_range_spread"], summary["paper_range_pyvrp_use"]
    worst = max(spread, key=spread.get)
    lines += [
        "",
        "Storage and battery use are those of each plan's fullest route, averaged over the instances (100 %: the "
        "limit binds).",
        f"Over the paper's range the largest change of any method's energy is {100 * spread[worst]:.2f} % ({worst}): "
        f"the curves are {'flat' if summary['flat_in_paper_range'] else 'not flat'}. There PyVRP's fullest route "
        f"uses {100 * use['storage']:.0f} % of the storage and {100 * use['battery']:.0f} % of the battery: "
        + binding_statement(use),
        "",
    ]
    return "\n".join(lines)


def plot_storage(summary: dict[str, Any]) -> bytes:
    import matplotlib  # here, not above: importing a module must choose no backend

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    names = [*METHODS, *ANCHORS]
    figure, axes = plt.subplots(1, 2, figsize=(11, 4))
    for axis, range_name in zip(axes, ("paper", "binding"), strict=True):
        points = [point for point in summary["points"] if point["range"] == range_name]
        mbs = [point["storage_mb"] for point in points]
        for k, name in enumerate(names):
            means = [point["rows"][k]["energy_wh"]["mean"] for point in points]
            stds = [point["rows"][k]["energy_wh"]["std"] for point in points]
            style = "-o" if name in METHODS else "--s"
            axis.errorbar(mbs, means, yerr=stds, fmt=style, capsize=3, label=name, markersize=4)
        axis.set_xlabel("UAV storage (MB)")
        axis.set_ylabel("energy (Wh)")
        axis.set_title("paper's range" if range_name == "paper" else "range where storage binds")
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return figure_png(figure)


TABLE5 = Experiment(
    "table5",
    "Table V: encoders for Case 2 (GNN, GPN, ATOM, MAIT) trained by T-GRPO on equal budgets, with anchors",
    settings,
    table5_units,
    summarise_table5,
    markdown_table5,
    plot_table5,
)
STORAGE = Experiment(
    "storage",
    "Storage-capacity figure: Case 2 energy of every Table V method and anchor against UAV storage",
    settings,
    storage_units,
    summarise_storage,
    markdown_storage,
    plot_storage,
)
