"""Every shipped checkpoint loads (weights only) and beats the greedy heuristic on 3 fixed instances it serves
(``greedy`` routes for Case 2, ``greedy_move`` for Case 1)."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pytest

from armait.checkpoint_io import read_checkpoint, shipped_digests
from armait.checkpoints import (
    MEC_CONTINUOUS_SHIPPED,
    MEC_SHIPPED,
    SECTOR_SHIPPED,
    SHIPPED,
    checkpoint_for,
    load_mec_continuous_planner,
    load_mec_planner,
    load_planner,
    shipped_path,
)
from armait.recipes import RECIPES
from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.mec import UavMecEnv
from armait_envs.mec_baselines import GreedyMove, Hover, KMeansHover
from armait_envs.solvers import GreedySolver, tours_needed
from armait_rag.knowledge_base import architecture_rules
from armait_rag.spec import pick_architecture

#: Fixed instances: seeds outside every training and validation range (training draws seeds below 2^31 - 1).
SEEDS = (2**31 + 5000, 2**31 + 5001, 2**31 + 5002)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_checkpoint_beats_greedy_on_fixed_instances(name):
    path = shipped_path(name)
    assert path.is_file(), f"shipped checkpoint {path} is missing"
    assert path.stat().st_size <= 10 * 2**20
    planner = load_planner(path, "greedy")
    n = int(planner.metadata["n_devices"]) if "n_devices" in planner.metadata else int(planner.env_kwargs["n_devices"])
    env = UavDataCollectionEnv(n_devices=n, n_uavs=4)
    for seed in SEEDS:
        instance = env.sample_instance(seed=seed)
        learned = planner.evaluate(env, instance)
        greedy = GreedySolver().evaluate(env, instance)
        assert learned["invalid_actions"] == 0 and learned["uncollected"] <= greedy["uncollected"]
        assert learned["energy_j"] < greedy["energy_j"], (name, seed)


def test_mec_checkpoint_beats_greedy_move_on_fixed_instances():
    path = shipped_path(MEC_SHIPPED)
    assert path.is_file(), f"shipped checkpoint {path} is missing"
    assert path.stat().st_size <= 10 * 2**20
    planner = load_mec_planner()
    env = UavMecEnv(**planner.env_kwargs)
    for seed in SEEDS:
        instance = env.sample_instance(seed=seed)
        learned = planner.evaluate(env, instance)
        greedy = GreedyMove().evaluate(env, instance)
        assert learned["episode_boundary_violations"] == 0
        assert learned["episode_energy_j"] < greedy["episode_energy_j"], seed


def test_continuous_checkpoint_beats_greedy_move_and_both_hovers_on_fixed_instances():
    """The paper's action space (issue 24's target): the shipped continuous policy with its default search, the
    priced search over its proposals and grid-priced's grid."""
    path = shipped_path(MEC_CONTINUOUS_SHIPPED)
    assert path.is_file(), f"shipped checkpoint {path} is missing"
    assert path.stat().st_size <= 10 * 2**20
    planner = load_mec_continuous_planner()
    assert planner.search == "priced+grid"
    env = UavMecEnv(**planner.env_kwargs)
    for seed in SEEDS:
        instance = env.sample_instance(seed=seed)
        learned = planner.evaluate(env, instance, seed=0)
        assert learned["episode_boundary_violations"] == 0
        for baseline in (GreedyMove(), KMeansHover(), Hover()):
            assert learned["episode_energy_j"] < baseline.evaluate(env, instance)["episode_energy_j"], (baseline, seed)


def test_checkpoint_for_picks_the_smallest_that_serves():
    assert checkpoint_for(20).stem == "dc50"
    assert checkpoint_for(51).stem == "dc100"
    assert checkpoint_for(100).stem == "dc100"
    assert checkpoint_for(101).stem == "dc200"
    assert checkpoint_for(500).stem == "dc200"
    assert checkpoint_for(5000).stem == "dc200"  # decomposed into sectors it serves
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="n_devices must be a positive integer"):
            checkpoint_for(bad)


def test_a_checkpoint_outside_the_shipped_folder_serves_more_devices_only_when_asked(tmp_path):
    copy = tmp_path / "candidate.pt"
    shutil.copyfile(shipped_path("dc200"), copy)
    assert load_planner(copy, "greedy", n_devices=500).max_devices == 200
    assert load_planner(copy, "greedy", n_devices=500, serve=500).max_devices == 500
    assert load_planner(copy, "greedy", n_devices=300, serve=500).max_devices == 300


def test_the_n200_checkpoint_serves_the_papers_scale_in_sectors():
    planner = load_planner(shipped_path("dc200"), "greedy", n_devices=500)
    assert planner.max_devices == planner.direct_devices == 200
    env = UavDataCollectionEnv(n_devices=500, n_uavs=4)
    instance = env.sample_instance(seed=SEEDS[0])
    assert len(planner.decomposition(instance, env).parts) == tours_needed(instance, env) == 3
    learned = planner.evaluate(env, instance)
    greedy = GreedySolver().evaluate(env, instance)
    assert learned["invalid_actions"] == 0 and learned["uncollected"] == 0
    assert learned["energy_j"] < greedy["energy_j"]


def test_shipped_checkpoints_match_their_recorded_sha256():
    digests = shipped_digests()
    names = [*SHIPPED, SECTOR_SHIPPED, MEC_SHIPPED, MEC_CONTINUOUS_SHIPPED]
    assert sorted(digests) == sorted(f"{name}.pt" for name in names)
    for name in names:
        assert hashlib.sha256(shipped_path(name).read_bytes()).hexdigest() == digests[f"{name}.pt"]


def test_a_shipped_planner_builds_its_sectors_with_the_shipped_sector_policy(tmp_path):
    """By default a shipped Case 2 planner's sectors are planned by dcsec.pt; a copy of the same file elsewhere (not
    shipped) and ``sectors=None`` use the file's own policy, and a decomposed plan differs between the two."""
    shipped = load_planner(shipped_path("dc200"), "greedy", n_devices=600)
    assert shipped.metadata["sector_checkpoint"] == f"{SECTOR_SHIPPED}.pt"
    assert "sector_checkpoint" not in load_planner(shipped_path("dc200"), "greedy", sectors=None).metadata
    copy = tmp_path / "dc200.pt"
    shutil.copyfile(shipped_path("dc200"), copy)
    assert "sector_checkpoint" not in load_planner(copy, "greedy").metadata
    env = UavDataCollectionEnv(n_devices=600, n_uavs=8)
    instance = env.sample_instance(seed=3)
    own = load_planner(copy, "greedy", n_devices=600).evaluate(env, instance, seed=0)
    sectors = shipped.evaluate(env, instance, seed=0)
    assert own["uncollected"] == sectors["uncollected"] == 0 and own["energy_j"] != sectors["energy_j"]


def test_an_altered_shipped_checkpoint_is_refused_before_it_is_read(tmp_path, monkeypatch):
    import armait.checkpoint_io as checkpoint_io

    folder = tmp_path / "checkpoints"
    folder.mkdir()
    data = bytearray(shipped_path("dc50").read_bytes())
    data[-100] ^= 0xFF  # one flipped byte inside the weights
    (folder / "dc50.pt").write_bytes(bytes(data))
    (folder / "SHA256SUMS").write_text((checkpoint_io.SHIPPED_FOLDER / "SHA256SUMS").read_text())
    (folder / "extra.pt").write_bytes(shipped_path("dc50").read_bytes())
    monkeypatch.setattr(checkpoint_io, "SHIPPED_FOLDER", folder)
    with pytest.raises(ValueError, match="dc50.pt' is altered: SHA-256"):
        load_planner(folder / "dc50.pt")
    with pytest.raises(ValueError, match="not listed in its SHA256SUMS"):
        load_planner(folder / "extra.pt")


@pytest.mark.parametrize("name", sorted(name for name, recipe in RECIPES.items() if recipe.init_from is not None))
def test_a_recipe_that_starts_from_another_names_its_run_and_model(name):
    """A later stage starts from an earlier recipe's output (``runs/<recipe>/planner.pt``, where that recipe's recorded
    command writes it; no snapshot is kept in git) or from a shipped checkpoint, with the stage's architecture or one
    the stage grows deeper. The distance prior has no weights, so a stage may set another one."""
    recipe = RECIPES[name]
    if recipe.init_from.startswith("armait/checkpoints/"):
        saved = dict(read_checkpoint(Path(__file__).resolve().parents[1] / recipe.init_from)["policy_kwargs"])
    else:
        folder, _, file = recipe.init_from.removeprefix("runs/").partition("/")
        assert recipe.init_from.startswith("runs/") and file == "planner.pt" and folder in RECIPES and folder != name
        saved = dict(RECIPES[folder].policy_kwargs)
    wanted = dict(recipe.policy_kwargs)
    for kwargs in (saved, wanted):
        kwargs.pop("distance_bias", None)
    assert saved.pop("n_layers") <= wanted.pop("n_layers")
    assert saved == wanted


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_each_shipped_checkpoint_has_the_architecture_the_rule_recommends_for_its_training_size(name):
    payload = read_checkpoint(shipped_path(name))
    rule = pick_architecture([architecture_rules()], "data_collection", int(payload["env_kwargs"]["n_devices"]))
    recommended = rule["policy_kwargs"]
    assert {key: payload["policy_kwargs"][key] for key in recommended} == recommended
