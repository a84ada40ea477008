"""``armait solve --instances`` and ``armait train-planner``: outputs, resumption and clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from armait.cli import main
from armait.planner import LearnedPlanner, make_policy
from armait.recipes import CPU_POLICY
from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.solvers import SOLVERS, GreedySolver

TINY_POLICY = {**CPU_POLICY, "d_model": 32, "n_heads": 4, "n_layers": 1}
OUTPUT_KEYS = {"energy_wh", "route_length_m", "n_routes", "uncollected", "invalid_actions", "solve_time_s", "routes"}


def write_instances(path, n_devices=(6, 7), n_uavs=2):
    items = []
    for k, n in enumerate(n_devices):
        inst = UavDataCollectionEnv(n_devices=n, n_uavs=n_uavs).sample_instance(seed=k)
        items.append({key: value.tolist() for key, value in inst.items()} | {"n_uavs": n_uavs})
    path.write_text(json.dumps(items))
    return items


@pytest.fixture
def checkpoint(tmp_path):
    kwargs = {"n_devices": 8, "n_uavs": 2}
    planner = LearnedPlanner(make_policy(kwargs, TINY_POLICY), kwargs, metadata={"policy_kwargs": TINY_POLICY})
    return planner.save(tmp_path / "tiny.pt")


def test_solve_offers_every_classical_solver():
    from armait.solve import PLANNERS

    assert set(PLANNERS) == {"learned", *SOLVERS, "pyvrp-warm", "learned+pyvrp"}


def test_solve_routes_replay_to_the_reported_energy(tmp_path, checkpoint):
    items = write_instances(tmp_path / "in.json")
    out = tmp_path / "out.json"
    planners = "learned,learned+pyvrp,pyvrp-warm,savings"
    argv = ["solve", "--instances", str(tmp_path / "in.json"), "--planners", planners, "--checkpoint", str(checkpoint)]
    assert main([*argv, "--time-limit", "0.3", "--search", "greedy", "--json", str(out)]) == 0
    for item, row in zip(items, json.loads(out.read_text())["results"], strict=True):
        env = UavDataCollectionEnv(n_devices=len(item["data_mb"]), n_uavs=2)
        instance = {key: np.asarray(item[key]) for key in ("depot_xy", "devices_xy", "data_mb")}
        for name in planners.split(","):
            routes = row[name]["routes"]
            assert sorted(device for route in routes for device in route) == list(range(len(item["data_mb"])))
            info = env.replay_routes(routes, instance=instance)
            assert info["energy_wh"] == pytest.approx(row[name]["energy_wh"], rel=1e-12)
        # the warm starts never end above the plan they start from
        assert row["pyvrp-warm"]["energy_wh"] <= row["savings"]["energy_wh"] + 1e-9
        assert row["learned+pyvrp"]["energy_wh"] <= row["learned"]["energy_wh"] + 1e-9


def test_solve_distance_bias_replaces_the_checkpoints_prior(tmp_path, checkpoint):
    write_instances(tmp_path / "in.json")
    plans = []
    for alpha in ("0", "0", "50"):
        out = tmp_path / f"out_{len(plans)}.json"
        argv = ["solve", "--instances", str(tmp_path / "in.json"), "--planners", "learned", "--search", "greedy"]
        assert main([*argv, "--checkpoint", str(checkpoint), "--distance-bias", alpha, "--json", str(out)]) == 0
        plans.append([row["learned"]["route_length_m"] for row in json.loads(out.read_text())["results"]])
    assert plans[0] == plans[1]
    # alpha = 50 outweighs the untrained logits (|u| <= 10): greedy decoding becomes nearest-neighbour, so it differs.
    assert plans[2] != plans[0]


def test_solve_instances_writes_every_planner_scored_by_the_env(tmp_path, checkpoint):
    items = write_instances(tmp_path / "in.json")
    out = tmp_path / "out.json"
    planners = "learned,learned+ls,pyvrp,savings,nearest,greedy4,sweep"
    argv = ["solve", "--instances", str(tmp_path / "in.json"), "--planners", planners]
    argv += ["--checkpoint", str(checkpoint), "--time-limit", "0.1", "--search", "greedy", "--json", str(out)]
    assert main(argv) == 0
    results = json.loads(out.read_text())["results"]
    assert [row["n_devices"] for row in results] == [6, 7]
    assert len(results) == len(items)
    for row in results:
        for name in ("learned", "pyvrp", "savings", "nearest", "greedy4", "sweep"):
            assert set(row[name]) == OUTPUT_KEYS
            assert row[name]["invalid_actions"] == 0 and row[name]["uncollected"] == 0
        assert row["pyvrp"]["energy_wh"] <= row["greedy4"]["energy_wh"] + 1e-9
        assert row["learned+ls"]["energy_wh"] <= row["learned"]["energy_wh"] + 1e-12
        assert row["learned+ls"]["uncollected"] == 0 and row["learned+ls"]["invalid_actions"] == 0
        assert 1 <= row["learned"]["n_routes"] <= 2 and row["learned"]["route_length_m"] > 0
        # Energy is flight (7.5 J per metre) plus climbs and hovers, so it is at least the flight of the route length.
        for name in ("learned", "greedy4"):
            assert row[name]["energy_wh"] * 3600 >= 7.5 * row[name]["route_length_m"]
    greedy = UavDataCollectionEnv(n_devices=6, n_uavs=2)
    instance = {key: np.asarray(items[0][key]) for key in ("depot_xy", "devices_xy", "data_mb")}
    info = GreedySolver().evaluate(greedy, instance)
    assert results[0]["greedy4"]["energy_wh"] == pytest.approx(info["energy_wh"], rel=1e-12)
    assert results[0]["greedy4"]["route_length_m"] == pytest.approx(sum(info["route_lengths_m"]), rel=1e-12)


@pytest.mark.parametrize(
    ("edit", "fragment"),
    [
        (lambda items: items[0].pop("data_mb"), "instances[0]: missing key(s) ['data_mb']"),
        (lambda items: items[1].update(storage_mb=-3), "instances[1].storage_mb must be a positive number"),
        (lambda items: items[0].update(devices_xy=[[1, 2]]), "instances[0]: devices_xy must have shape (N, 2)"),
        (
            lambda items: items[0].update(devices_xy=[[5000.0, 1.0]] * 6),
            "instances[0]: instance['devices_xy'] must lie",
        ),
        (lambda items: items[1].update(depot_xy=["a", 1]), "instances[1].depot_xy must be a numeric array"),
    ],
)
def test_solve_rejects_bad_instances_with_the_field(tmp_path, capsys, checkpoint, edit, fragment):
    items = write_instances(tmp_path / "in.json")
    edit(items)
    (tmp_path / "in.json").write_text(json.dumps(items))
    out = tmp_path / "out.json"
    out.write_text("previous")
    argv = ["solve", "--instances", str(tmp_path / "in.json"), "--planners", "greedy4", "--json", str(out)]
    assert main(argv) == 2
    assert fragment in capsys.readouterr().err
    assert out.read_text() == "previous"  # nothing already written is lost


def test_solve_names_the_checkpoint_limit_and_other_bad_arguments(tmp_path, capsys, checkpoint):
    items = write_instances(tmp_path / "big.json", n_devices=(12,))
    argv = ["solve", "--instances", str(tmp_path / "big.json"), "--checkpoint", str(checkpoint)]
    assert main([*argv, "--planners", "learned", "--json", str(tmp_path / "o.json")]) == 0  # 12 > 8 slots: sectors
    assert json.loads((tmp_path / "o.json").read_text())["results"][0]["learned"]["invalid_actions"] == 0
    rng = np.random.default_rng(0)
    huge = {**items[0], "devices_xy": rng.uniform(0, 1000, (2500, 2)).tolist(), "data_mb": [0.5] * 2500, "n_uavs": 1}
    (tmp_path / "huge.json").write_text(json.dumps([huge]))
    argv_huge = ["solve", "--instances", str(tmp_path / "huge.json"), "--planners", "greedy4,learned"]
    assert main([*argv_huge, "--json", str(tmp_path / "h.json")]) == 2
    assert "instances[0]: n_uavs=1 is too small for 2500 devices" in capsys.readouterr().err
    assert not (tmp_path / "h.json").exists()  # refused before any planner ran
    assert main([*argv, "--planners", "learned,bogus", "--json", str(tmp_path / "o.json")]) == 2
    assert "--planners must be a comma-separated subset" in capsys.readouterr().err
    assert main([*argv, "--planners", "greedy4", "--search", "beam", "--json", str(tmp_path / "o.json")]) == 2
    assert "--search must be one of" in capsys.readouterr().err
    assert main([*argv, "--planners", "learned", "--distance-bias", "-1", "--json", str(tmp_path / "o.json")]) == 2
    assert "--distance-bias must be a finite number >= 0, got -1.0" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text("{not json")
    assert main(["solve", "--instances", str(tmp_path / "bad.json"), "--json", str(tmp_path / "o.json")]) == 2
    assert "is not JSON" in capsys.readouterr().err
    argv = ["solve", "--instances", str(tmp_path / "big.json"), "--planners", "greedy4", "--json", str(tmp_path)]
    assert main(argv) == 2
    assert "is a folder" in capsys.readouterr().err
    argv = ["solve", "--instances", str(tmp_path / "big.json"), "--planners", "greedy4,pyvrp-warm"]
    assert main([*argv, "--sector-checkpoint", str(checkpoint), "--json", str(tmp_path / "s.json")]) == 2
    assert "--sector-checkpoint serves the learned planners" in capsys.readouterr().err  # before: silently ignored
    assert not (tmp_path / "s.json").exists()


def test_train_planner_resumes_and_refuses_another_configuration(tmp_path, capsys):
    run = tmp_path / "run"
    sets = ["env.n_devices=6", "env.n_uavs=2", "group_size=4", "n_groups=2", "n_validation=2", "policy.d_model=32"]
    sets += ["policy.n_heads=4", "policy.n_layers=1"]
    argv = ["train-planner", "--recipe", "dc50-base", "--out", str(run), "--chunk", "60", "--pyvrp-s", "0.05"]
    argv += [item for s in sets for item in ("--set", s)]
    assert main([*argv, "--timesteps", "60"]) == 0
    first = json.loads((run / "state.json").read_text())
    assert main([*argv, "--timesteps", "150"]) == 0
    state = json.loads((run / "state.json").read_text())
    assert state["timesteps"] >= 150 and len(state["curve"]) > len(first["curve"])
    assert state["curve"][: len(first["curve"])] == first["curve"]
    assert (run / "planner.pt").is_file() and (run / "curve.png").is_file()
    LearnedPlanner.load(run / "planner.pt")
    best = min(range(len(state["curve"])), key=lambda k: (state["curve"][k]["energy_gap"], -k))  # ties: the later
    assert LearnedPlanner.load(run / "best.pt").metadata["timesteps"] == state["curve"][best]["timesteps"]
    assert main([*argv, "--set", "learning_rate=0.1", "--timesteps", "300"]) == 2
    assert "holds a run of another configuration" in capsys.readouterr().err
    assert main(["train-planner", "--recipe", "nope", "--out", str(run)]) == 2
    assert "recipe must be one of" in capsys.readouterr().err
    assert main([*argv, "--set", "bogus=1"]) == 2
    assert "not a recipe field" in capsys.readouterr().err


def test_learning_rate_decays_linearly_by_chunk_midpoint():
    from armait.recipes import get_recipe

    recipe = get_recipe("dc50-base").with_overrides(
        ["learning_rate=1e-3", "final_learning_rate=1e-4", "decay_timesteps=1000"]
    )
    # chunk [0, 200): midpoint 100 -> 1e-3 + 0.1 * (1e-4 - 1e-3); beyond the decay it stays at the final rate
    assert recipe.learning_rate_at(0, 200) == pytest.approx(1e-3 - 0.1 * 9e-4)
    assert recipe.learning_rate_at(400, 200) == pytest.approx(1e-3 - 0.5 * 9e-4)
    assert recipe.learning_rate_at(5000, 200) == pytest.approx(1e-4)
    assert get_recipe("dc50-base").learning_rate_at(10**7, 200) == 1e-3  # no decay set: constant


def test_train_planner_applies_the_decay_to_each_chunk(tmp_path):
    run = tmp_path / "run"
    sets = ["env.n_devices=6", "env.n_uavs=2", "group_size=4", "n_groups=2", "n_validation=2", "policy.d_model=32"]
    sets += ["policy.n_heads=4", "policy.n_layers=1", "final_learning_rate=1e-5", "decay_timesteps=100"]
    argv = ["train-planner", "--recipe", "dc50-base", "--out", str(run), "--chunk", "50", "--pyvrp-s", "0.05"]
    assert main([*argv, *[item for s in sets for item in ("--set", s)], "--timesteps", "150"]) == 0
    curve = json.loads((run / "state.json").read_text())["curve"]
    rates = [point["learning_rate"] for point in curve]
    assert rates[0] < 1e-3 and rates == sorted(rates, reverse=True) and rates[-1] == pytest.approx(1e-5)


def test_init_from_override_starts_a_stage_from_another_run(tmp_path, capsys):
    """``--set init_from=PATH`` (another seed's curriculum, benchmarks/curriculum.sh): the run starts from PATH."""
    from armait.recipes import get_recipe
    from armait.training import start_checkpoint

    sets = ["env.n_devices=6", "env.n_uavs=2", "group_size=4", "n_groups=2", "n_validation=1", "policy.d_model=32"]
    sets += ["policy.n_heads=4", "policy.n_layers=1"]
    options = [item for s in sets for item in ("--set", s)]
    argv = ["train-planner", "--chunk", "40", "--pyvrp-s", "0.05", "--timesteps", "40", *options]
    assert main([*argv, "--recipe", "dc50-base", "--out", str(tmp_path / "a")]) == 0
    start = tmp_path / "a" / "planner.pt"
    recipe = get_recipe("dc100").with_overrides([f"init_from={start}"])
    assert recipe.init_from == str(start) and start_checkpoint(recipe) == start
    assert main([*argv, "--recipe", "dc100", "--out", str(tmp_path / "b"), "--set", f"init_from={start}"]) == 0
    state = json.loads((tmp_path / "b" / "state.json").read_text())
    assert state["recipe"]["init_from"] == str(start)
    assert all(0.0 <= point["pointer_saturation"] <= 1.0 for point in state["curve"])  # the stall diagnostic
    missing = tmp_path / "none.pt"
    assert main([*argv, "--recipe", "dc100", "--out", str(tmp_path / "c"), "--set", f"init_from={missing}"]) == 2
    assert f"init_from {str(missing)!r} is not a file" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()  # refused before the run folder is made
    with pytest.raises(ValueError, match="--set init_from must name a planner checkpoint"):
        recipe.with_overrides(["init_from= "])


def test_symmetric_groups_give_each_member_its_symmetry_and_train(tmp_path):
    """``--set symmetries=8``: member g of every group sees symmetry g % 8; a short run trains and its planner loads."""
    from armait.recipes import get_recipe

    recipe = get_recipe("dc50-base").with_overrides(["group_size=10", "n_groups=2", "symmetries=8"])
    assert recipe.member_symmetries() == [0, 1, 2, 3, 4, 5, 6, 7, 0, 1] * 2
    assert recipe.tgrpo_arguments()["check_shared_start"] is False
    assert get_recipe("dc50-base").tgrpo_arguments()["check_shared_start"] is True
    with pytest.raises(ValueError, match="symmetries must be an integer in \\[1, 8\\], got '9'"):
        recipe.with_overrides(["symmetries=9"])
    run = tmp_path / "run"
    sets = ["env.n_devices=6", "env.n_uavs=2", "group_size=6", "n_groups=2", "n_validation=1", "policy.d_model=32"]
    sets += ["policy.n_heads=4", "policy.n_layers=1", "symmetries=8"]
    argv = ["train-planner", "--recipe", "dc50-base", "--out", str(run), "--chunk", "60", "--pyvrp-s", "0.05"]
    assert main([*argv, *[item for s in sets for item in ("--set", s)], "--timesteps", "60"]) == 0
    LearnedPlanner.load(run / "planner.pt")


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [
        ("--n-devices", "100000", "--n-devices must be in [1, 10000], got 100000"),
        ("--n-devices", "0", "--n-devices must be in [1, 10000], got 0"),
        ("--n-uavs", "0", "--n-uavs must be in [1, 100], got 0"),
    ],
)
def test_random_solve_bounds_its_size_before_allocating(tmp_path, capsys, flag, value, message):
    assert main(["solve", flag, value, "--out", str(tmp_path / "o")]) == 2
    assert f"armait solve: error: {message}" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(("flag", "value"), [("--planners", "greedy4"), ("--json", "out.json")])
def test_random_solve_refuses_the_options_it_would_ignore(tmp_path, capsys, monkeypatch, flag, value):
    monkeypatch.chdir(tmp_path)
    assert main(["solve", "--n-devices", "20", flag, value, "--out", "o"]) == 2
    # before: exit 0, every classical solver run into --out, and no out.json written
    assert (
        capsys.readouterr().err == f"armait solve: error: {flag} needs --instances; without it, solve plans one "
        "random instance into --out\n"
    )
    assert list(tmp_path.iterdir()) == []


def test_a_plan_that_leaves_devices_uncollected_says_so_on_the_console(tmp_path, capsys):
    items = write_instances(tmp_path / "in.json", n_devices=(10,), n_uavs=1)
    items[0]["storage_mb"] = 0.1  # no device's data fits
    (tmp_path / "in.json").write_text(json.dumps(items))
    argv = ["solve", "--instances", str(tmp_path / "in.json"), "--planners", "greedy4", "--json", str(tmp_path / "o")]
    assert main(argv) == 0
    assert "greedy4 0.00 Wh (10 of 10 devices uncollected)" in capsys.readouterr().out


def test_solve_refuses_to_write_over_its_input_or_into_a_missing_folder_before_solving(tmp_path, capsys):
    write_instances(tmp_path / "in.json")
    before = (tmp_path / "in.json").read_text()
    (tmp_path / "link.json").symlink_to(tmp_path / "in.json")
    for target in ("in.json", "link.json"):
        argv = ["solve", "--instances", str(tmp_path / "in.json"), "--planners", "greedy4", "--json"]
        assert main([*argv, str(tmp_path / target)]) == 2
        assert "is the --instances file: writing it would destroy the input" in capsys.readouterr().err
    assert (tmp_path / "in.json").read_text() == before
    argv = ["solve", "--instances", str(tmp_path / "in.json"), "--planners", "greedy4"]
    assert main([*argv, "--json", str(tmp_path / "in.json" / "o.json")]) == 2
    err = capsys.readouterr()
    assert "lies under the file" in err.err and "instance 0" not in err.out  # refused before any planner ran
    assert main([*argv, "--json", str(tmp_path / "new" / "o.json")]) == 0  # a missing folder is created
    assert (tmp_path / "new" / "o.json").is_file()


def test_the_renamed_greedy_planner_names_its_new_name(tmp_path, capsys):
    write_instances(tmp_path / "in.json")
    argv = ["solve", "--instances", str(tmp_path / "in.json"), "--planners", "savings,greedy+ls"]
    assert main([*argv, "--json", str(tmp_path / "o.json")]) == 2
    error = capsys.readouterr().err.strip()
    assert error == (
        "armait solve: error: --planners: 'greedy+ls' is now 'greedy4+ls' (four interleaved nearest-neighbour "
        "tours; 'nearest' is the single-tour one)"
    )
    assert not (tmp_path / "o.json").exists()
