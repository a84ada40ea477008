"""The continuous Case 1 planner (armait/mec_continuous.py), MAIT's pair-feature decoder and ``armait solve
--scenario mec``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch as th

from armait.cli import main
from armait.mec_continuous import MecContinuousPlanner, make_continuous_policy
from armait_envs.mec import UavMecEnv
from armait_envs.mec_actions import DisplacementActions
from armait_policies.extractor import DecoderLayer, PairFeatures
from armait_policies.grouped import InstanceGroups
from armait_policies.heads import OffsetHead

TINY = {
    "d_model": 16,
    "n_heads": 2,
    "n_layers": 2,
    "attention_ratio": 0.5,
    "encoder_kwargs": {"mamba_headdim": 16, "chunk_size": 8, "d_state": 8},
    "extractor_kwargs": {"node_state": "pairs"},
}
SMALL = {"n_ues": 15, "n_uavs": 3, "n_slots": 6}
#: How far below hovering the learning check's policy must end (its mean moves, on the run's validation instances).
LEARNED_BELOW_HOVER = 0.97


@pytest.fixture(scope="module")
def planner():
    th.manual_seed(0)
    policy = make_continuous_policy(SMALL, TINY)
    return MecContinuousPlanner(policy, SMALL, metadata={"policy_kwargs": TINY}, search="mean")


def test_an_untrained_policy_hovers(planner):
    """The head's mean starts near 0, which the displacement parametrisation maps to hovering
    (armait_envs.mec_actions)."""
    env = UavMecEnv(**SMALL)
    instance = env.sample_instance(seed=4)
    obs, _ = env.reset(options={"instance": instance})
    action, _ = planner.policy_for(env).predict(obs, deterministic=True)
    assert np.abs(action).max() < 0.05  # under 1.5 m of the 30 m a slot allows
    info = planner.evaluate(env, instance, seed=0)
    assert info["episode_boundary_violations"] == 0
    assert np.linalg.norm(env.uav_xy - instance["uav_xy"], axis=1).max() < 0.05 * env.d_max * env.n_slots


def test_checkpoint_round_trip_flies_the_same_plan(planner, tmp_path):
    env = UavMecEnv(**SMALL)
    instance = env.sample_instance(seed=1)
    path = planner.save(tmp_path / "c.pt")
    loaded = MecContinuousPlanner.load(path, search="mean")
    assert loaded.evaluate(env, instance)["episode_energy_j"] == planner.evaluate(env, instance)["episode_energy_j"]
    from armait.mec_planner import MecLearnedPlanner

    with pytest.raises(ValueError, match="not a Case 1 \\(mec-moves\\)"):
        MecLearnedPlanner.load(path)
    moves = tmp_path / "moves.pt"
    from armait.checkpoint_io import write_checkpoint

    write_checkpoint(moves, planner.policy_for(UavMecEnv(**SMALL)), SMALL, {}, planner="mec-moves", move_kwargs={})
    with pytest.raises(ValueError, match="not a continuous"):
        MecContinuousPlanner.load(moves)


def test_one_file_flies_more_ues_and_fewer_uavs_and_refuses_more(planner):
    for kwargs in ({**SMALL, "n_ues": 40}, {**SMALL, "n_uavs": 2}, {**SMALL, "n_ues": 10, "max_ues": 25}):
        env = UavMecEnv(**kwargs)
        info = planner.evaluate(env, env.sample_instance(seed=2), seed=0)
        assert math.isfinite(info["episode_energy_j"])
    bigger = UavMecEnv(**{**SMALL, "n_uavs": 5})
    assert planner.mismatches(bigger.config) == ["n_uavs=5 is more than the 3 UAVs the checkpoint was trained with"]
    with pytest.raises(ValueError, match="n_uavs=5"):
        planner.evaluate(bigger, bigger.sample_instance(seed=0))


def priced(planner: MecContinuousPlanner, n_samples: int = 8) -> MecContinuousPlanner:
    return MecContinuousPlanner(planner.policy, SMALL, planner.metadata, search="priced", n_samples=n_samples)


def test_the_priced_search_flies_its_choices_reproducibly_and_beats_the_mean(planner):
    env = UavMecEnv(**SMALL)
    for seed in (2, 3):
        instance = env.sample_instance(seed=seed)
        search = priced(planner)
        moves = search._priced_moves(search.policy_for(env), env_reset(env, instance), seed)
        info = search.evaluate(env, instance, seed=seed)
        # The replay on the scoring env charges what the search priced: re-fly its moves on a fresh env.
        flight, total = DisplacementActions(UavMecEnv(**SMALL)), 0.0
        flight.reset(options={"instance": instance})
        for action in moves:
            total += flight.step(action)[4]["energy_step_j"]
        assert info["episode_energy_j"] == pytest.approx(total, rel=1e-12)
        assert info["episode_boundary_violations"] == 0
        assert search.evaluate(env, instance, seed=seed)["episode_energy_j"] == info["episode_energy_j"]
        # Each slot keeps the cheapest of moves that include the mean's, so the first slot costs no more than the
        # mean's; over these seeded episodes the search is cheaper than the mean alone.
        obs, _ = env.reset(options={"instance": instance})
        mean_action = planner.policy_for(env).predict(obs, deterministic=True)[0]
        assert first_slot_energy(instance, moves[0]) <= first_slot_energy(instance, mean_action)
        assert info["episode_energy_j"] < planner.evaluate(env, instance, seed=seed)["episode_energy_j"]


def test_priced_plus_grid_prices_the_policys_draws_and_the_grid_from_the_policys_mean(planner, monkeypatch):
    """``"priced+grid"`` prices the same draws as ``"priced"`` (same seed) and then every in-area grid move of
    ``grid-priced``, from the policy's mean moves; its first slot costs no more than the mean's, and it flies what it
    planned."""
    import armait.mec_continuous as module
    from armait_envs.mec_search import grid_moves, grid_proposals, priced_search

    env = UavMecEnv(**SMALL)
    instance = env.sample_instance(seed=5)
    seen: dict[str, tuple] = {}

    def recording(base, n_rows, propose):
        def wrapped(obs, uav_xy):
            start, proposals = propose(obs, uav_xy)
            seen.setdefault(search.search, (n_rows, start, proposals, uav_xy))
            return start, proposals

        return priced_search(base, n_rows, wrapped)

    monkeypatch.setattr(module, "priced_search", recording)
    results = {}
    for name in ("priced", "priced+grid"):
        search = MecContinuousPlanner(planner.policy, SMALL, planner.metadata, search=name, n_samples=8)
        results[name] = search.evaluate(env, instance, seed=7)
    (rows, start, proposals, uav_xy), (grid_rows, grid_start, both, _) = seen["priced"], seen["priced+grid"]
    grid = grid_moves()
    assert (rows, grid_rows) == (8, 8 + len(grid))
    np.testing.assert_array_equal(grid_start, start)  # the policy's mean moves
    np.testing.assert_array_equal(both[:8], proposals)
    np.testing.assert_array_equal(both[8:], grid_proposals(grid, uav_xy, env.d_max, env.area))
    obs, _ = env.reset(options={"instance": instance})
    mean_action = planner.policy_for(env).predict(obs, deterministic=True)[0]
    search = MecContinuousPlanner(planner.policy, SMALL, planner.metadata, search="priced+grid", n_samples=8)
    moves = search._priced_moves(search.policy_for(env), env_reset(env, instance), 7)
    assert first_slot_energy(instance, moves[0]) <= first_slot_energy(instance, mean_action)
    assert results["priced+grid"]["episode_boundary_violations"] == 0
    assert "grid moves" in search.decoding


def first_slot_energy(instance: dict[str, np.ndarray], action: np.ndarray) -> float:
    flight = DisplacementActions(UavMecEnv(**SMALL))
    flight.reset(options={"instance": instance})
    return flight.step(action)[4]["energy_step_j"]


def env_reset(env: UavMecEnv, instance: dict[str, np.ndarray]) -> UavMecEnv:
    env.reset(options={"instance": instance})
    return env


def test_the_search_settings_are_checked():
    policy = make_continuous_policy(SMALL, TINY)
    for bad in ({"search": "beam"}, {"n_samples": 1}, {"n_samples": True}, {"n_samples": 4096}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            MecContinuousPlanner(policy, SMALL, search=bad.get("search", "priced"), n_samples=bad.get("n_samples", 8))
    with pytest.raises(ValueError, match="search must be one of"):
        MecContinuousPlanner.load("never-read.pt", search="beam")
    with pytest.raises(ValueError, match="greedy matching"):
        priced(MecContinuousPlanner(policy, SMALL)).evaluate(
            UavMecEnv(**SMALL, matching="min_cost"), UavMecEnv(**SMALL).sample_instance(seed=0)
        )


def test_pair_features_enter_as_attention_biases_and_value_terms():
    """DecoderLayer.forward_grouped with pairs against a direct float64 computation of one agent and head."""
    th.manual_seed(3)
    layer = DecoderLayer(8, 2, pair_features=5).double()
    batch, n_agents, n_stops = 3, 2, 5
    agents = th.randn(batch, n_agents, 8, dtype=th.float64)
    stops = th.randn(2, n_stops, 8, dtype=th.float64)
    pairs = PairFeatures(
        th.randn(batch, 4, n_stops, dtype=th.float64),
        th.randn(batch, n_agents, 2, dtype=th.float64),
        th.rand(batch, n_agents, n_stops, dtype=th.float64),
    )
    index = th.tensor([0, 1, 1])
    mask = th.ones(batch, n_agents, n_stops, dtype=th.bool)
    mask[2, :, 4] = False
    out = layer.forward_grouped(agents, stops, InstanceGroups(index, 2), mask, pairs)

    b, m, h, hd = 2, 1, 1, 4
    query = layer.query(layer.query_norm(agents[b, m]))[h * hd : (h + 1) * hd]
    context = layer.context_norm(th.cat([stops[index[b]], agents[b]]))
    keys, values = layer.key_value(context).split(8, dim=-1)
    keys, values = keys[:, h * hd : (h + 1) * hd], values[:, h * hd : (h + 1) * hd]
    logits = keys @ query / math.sqrt(hd)
    dense = pairs.dense()
    assert dense.shape == (batch, n_agents, n_stops, 5)
    logits[:n_stops] += dense[b, m] @ layer.pair_bias.weight[h]
    logits[4] = -math.inf  # the masked stop
    weights = th.softmax(logits, dim=0)
    head = weights @ values + (weights[:n_stops] @ dense[b, m]) @ layer.pair_value[h]
    # The layer's attention output for head h is ``head``; compare the update it makes through ``out``.
    z = th.zeros(8, dtype=th.float64)
    z[h * hd : (h + 1) * hd] = head
    layer_without = DecoderLayer(8, 2, pair_features=5).double()
    layer_without.load_state_dict(layer.state_dict())
    with th.no_grad():  # zero the other head's share of the output projection to isolate head h
        layer_without.out.weight[:, (1 - h) * hd : (2 - h) * hd] = 0.0
        layer.out.weight[:, (1 - h) * hd : (2 - h) * hd] = 0.0
    out = layer.forward_grouped(agents, stops, InstanceGroups(index, 2), mask, pairs)
    expected_mid = agents[b, m] + layer.out(z)
    expected = expected_mid + layer.mlp(layer.mlp_norm(expected_mid))
    th.testing.assert_close(out[b, m], expected)


def random_pairs(batch: int, n_agents: int, n_stops: int, n_stop_features: int) -> PairFeatures:
    return PairFeatures(
        th.randn(batch, n_stop_features, n_stops, dtype=th.float64),
        th.randn(batch, n_agents, 2, dtype=th.float64),
        th.rand(batch, n_agents, n_stops, dtype=th.float64),
    )


def test_pair_features_dense_holds_the_stop_features_the_offset_and_the_distance():
    pairs = random_pairs(2, 3, 4, 5)
    dense = pairs.dense()
    assert dense.shape == (2, 3, 4, pairs.width) and pairs.width == 6
    b, m, k = 1, 2, 3
    th.testing.assert_close(dense[b, m, k, :3], pairs.stop[b, :3, k])
    th.testing.assert_close(dense[b, m, k, 3:5], pairs.stop[b, 3:, k] - pairs.agent_positions[b, m])
    assert dense[b, m, k, 5] == pairs.distances[b, m, k]


def test_decoder_layer_without_a_key_mask_and_with_rows_in_instance_order_equals_the_general_path():
    th.manual_seed(4)
    layer = DecoderLayer(8, 2, pair_features=5).double()
    stops = th.randn(3, 6, 8, dtype=th.float64)
    index = th.tensor([0, 0, 1, 2, 2])
    agents = th.randn(5, 2, 8, dtype=th.float64)
    pairs = random_pairs(5, 2, 6, 4)
    in_order = layer.forward_grouped(agents, stops, InstanceGroups(index, 3), None, pairs)
    every_stop = th.ones(5, 2, 6, dtype=th.bool)
    th.testing.assert_close(in_order, layer.forward_grouped(agents, stops, InstanceGroups(index, 3), every_stop, pairs))
    shuffle = th.tensor([3, 0, 4, 2, 1])
    shuffled_pairs = PairFeatures(*(part[shuffle] for part in pairs))
    shuffled = layer.forward_grouped(agents[shuffle], stops, InstanceGroups(index[shuffle], 3), None, shuffled_pairs)
    th.testing.assert_close(shuffled, in_order[shuffle])


def test_offset_head_is_a_gain_times_the_attended_offsets_plus_a_linear_map():
    """OffsetHead against eq. 16's mean written out per row in float64: g C sum_k softmax_k(u_mk) r_mk + W h_m."""
    th.manual_seed(5)
    head = OffsetHead(8, pair_features=5, offset_scale=3.0).double()
    with th.no_grad():
        head.gain.fill_(0.7)
    stops = th.randn(2, 6, 8, dtype=th.float64)
    index = th.tensor([1, 0, 1])
    agents = th.randn(3, 2, 8, dtype=th.float64)
    pairs = random_pairs(3, 2, 6, 4)
    stop_mask = th.ones(2, 6, dtype=th.bool)
    stop_mask[0, 5] = False
    mean = head(agents, stops, stop_mask, InstanceGroups(index, 2), pairs)
    dense = pairs.dense()
    for b in range(3):
        for m in range(2):
            scores = head.key(stops[index[b]]) @ head.query(agents[b, m]) / math.sqrt(8)
            scores = scores + dense[b, m] @ head.pair_bias.weight[0]
            scores[~stop_mask[index[b]]] = -math.inf
            offsets = dense[b, m, :, 2:4]
            expected = 0.7 * 3.0 * th.softmax(scores, dim=0) @ offsets + head.linear(agents[b, m])
            th.testing.assert_close(mean[b, m], expected)


def test_solve_mec_writes_one_row_per_seed_and_planner(planner, tmp_path):
    checkpoint = planner.save(tmp_path / "c.pt")
    out = tmp_path / "mec.json"
    argv = ["solve", "--scenario", "mec", "--seeds", "3,4", "--n-ues", "15", "--n-uavs", "3", "--n-slots", "6"]
    planners = "continuous,continuous+grid,greedy_move,kmeans_hover,hover,random"
    assert main([*argv, "--planners", planners, "--checkpoint", str(checkpoint), "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert (payload["n_ues"], payload["n_uavs"], payload["n_slots"]) == (15, 3, 6)
    rows = payload["results"]
    assert [(row["seed"], row["planner"]) for row in rows] == [(s, p) for s in (3, 4) for p in planners.split(",")]
    for row in rows:
        assert set(row) == {"seed", "planner", "energy_j", "boundary_violations", "solve_time_s"}
        assert row["energy_j"] > 0
        assert row["boundary_violations"] == 0 or row["planner"] == "random"  # random moves do cross the edge
    hover = [row["energy_j"] for row in rows if row["planner"] == "hover"]
    env = UavMecEnv(**SMALL)
    from armait_envs.mec_baselines import Hover

    assert hover == [Hover().evaluate(env, env.sample_instance(seed=s), seed=s)["episode_energy_j"] for s in (3, 4)]
    with_grid = MecContinuousPlanner.load(checkpoint, search="priced+grid")
    assert [row["energy_j"] for row in rows if row["planner"] == "continuous+grid"] == [
        with_grid.evaluate(env, env.sample_instance(seed=s), seed=s)["episode_energy_j"] for s in (3, 4)
    ]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--seeds", "1,x"], "--seeds must be comma-separated integers"),
        (["--seeds", "-1"], "--seeds entries"),
        (["--seeds", "1", "--planners", "hover,bogus"], "--planners must be distinct names"),
        (["--seeds", "1", "--n-ues", "0"], "--n-ues must be in"),
        (["--seeds", "1", "--n-uavs", "8", "--planners", "moves"], "--planners moves cannot fly this mission"),
        ([], "--scenario mec needs --seeds"),
    ],
)
def test_solve_mec_refuses_bad_arguments_with_one_line(tmp_path, capsys, extra, message):
    argv = ["solve", "--scenario", "mec", "--json", str(tmp_path / "o.json"), *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "o.json").exists()


@pytest.mark.slow
def test_t_grpo_learns_to_move_below_hovering(tmp_path):
    """The shipped recipe's first three chunks (783,360 steps, about 10 min on one core; seeded, so they replay the
    shipped run's start): the policy starts at hovering (its mean is the zero displacement), and its mean moves must
    end clearly below the hover baseline on the run's validation instances, lower than after the first chunk, with
    no boundary violation. (On small instances, 40 UEs and 2 UAVs, the same budget left the curve within +-4 % of
    hovering: too little to learn from, so the check runs at the paper's size.)"""
    from armait.recipes import get_recipe
    from armait.training import train_planner, validation_instances
    from armait_envs.mec_baselines import Hover

    recipe = get_recipe("mec100-continuous")
    state = train_planner(recipe, tmp_path, 783_360, seed=0, chunk_timesteps=250_000, pyvrp_s=0.0)
    env = UavMecEnv(**recipe.env_kwargs)
    hover = np.mean([Hover().evaluate(env, inst, seed=0)["episode_energy_j"] for inst in validation_instances(recipe)])
    first, last = (np.mean(point["energy_j"]) for point in (state["curve"][0], state["curve"][-1]))
    assert state["curve"][-1]["episode_boundary_violations"] == 0
    assert last < first
    assert last < LEARNED_BELOW_HOVER * hover


def _pairs_extractor_and_batch(compile_decoder: bool):
    """A pairs-mode extractor (one decoder layer) and a (2 instances x 3 rows) MecVecEnv observation batch."""
    from stable_baselines3.common.utils import obs_as_tensor

    from armait_envs.mec_batched import MecVecEnv
    from armait_policies.extractor import MaitExtractor
    from sb3_tgrpo.tgrpo import set_reset_seeds

    env = MecVecEnv(6, **SMALL)
    set_reset_seeds(env, [4, 4, 4, 9, 9, 9])
    obs = env.reset()
    obs = env.step(np.random.default_rng(0).uniform(-1, 1, (6, SMALL["n_uavs"], 2)))[0]
    th.manual_seed(1)
    kwargs = {key: value for key, value in TINY.items() if key != "extractor_kwargs"}
    extractor = MaitExtractor(
        env.observation_space, **kwargs, n_decoder_layers=1, node_state="pairs", compile_decoder=compile_decoder
    )
    return extractor, obs_as_tensor(obs, "cpu")


def test_compiled_decoder_equals_the_eager_one_in_value_and_gradient():
    from torch._dynamo.utils import counters

    eager, obs = _pairs_extractor_and_batch(compile_decoder=False)
    compiled, _ = _pairs_extractor_and_batch(compile_decoder=True)
    compiled.load_state_dict(eager.state_dict())
    with th.no_grad():  # inference stays eager: nothing is compiled
        th.testing.assert_close(compiled.encode(obs).agents, eager.encode(obs).agents)
    assert compiled._compiled_decoder is None
    outputs = []
    for extractor in (eager, compiled):
        tokens = extractor.encode(obs)
        assert tokens.groups.equal_blocks
        (tokens.agents.square().sum() + tokens.pooled.sum()).backward()
        grads = {name: p.grad.clone() for name, p in extractor.named_parameters() if p.grad is not None}
        outputs.append((tokens.agents.detach(), grads))
    assert compiled._compiled_decoder is not None and compiled.compile_decoder
    assert counters["stats"]["unique_graphs"] > 0  # dynamo traced the layer
    assert outputs[1][1].keys() == outputs[0][1].keys() and any("decoder" in name for name in outputs[0][1])
    th.testing.assert_close(outputs[1][0], outputs[0][0], rtol=1e-5, atol=1e-5)
    for name, grad in outputs[0][1].items():
        th.testing.assert_close(outputs[1][1][name], grad, rtol=1e-4, atol=1e-5, msg=name)


def test_a_decoder_that_fails_to_compile_warns_and_runs_eagerly(monkeypatch):
    def broken(function):
        def call(*args):
            raise RuntimeError("no C++ compiler")

        return call

    monkeypatch.setattr(th, "compile", broken)
    eager, obs = _pairs_extractor_and_batch(compile_decoder=False)
    compiled, _ = _pairs_extractor_and_batch(compile_decoder=True)
    compiled.load_state_dict(eager.state_dict())
    with pytest.warns(UserWarning, match="no C\\+\\+ compiler"):
        agents = compiled.encode(obs).agents
    assert not compiled.compile_decoder
    th.testing.assert_close(agents, eager.encode(obs).agents)


def test_the_grid_priced_expert_flies_grid_priceds_plan():
    """The expert a recipe clones with ``imitation_expert=grid-priced`` takes, slot by slot, the moves of the
    non-learned ``grid-priced`` row: its episodes score what that planner scores on the same instances."""
    from armait.imitation import expert_episodes
    from armait.scenarios.mec import CONTINUOUS_EXPERTS
    from armait_envs.mec_search import GridPriced

    env = DisplacementActions(UavMecEnv(**SMALL))
    act, on_reset = CONTINUOUS_EXPERTS["grid-priced"]()
    instances = []

    def recording(env, obs):
        if env.unwrapped.slot == 0:
            instances.append(env.unwrapped.instance)
        return act(env, obs)

    observations, actions = expert_episodes(env, 2, 3, recording, on_reset)
    assert len(observations) == len(actions) == 2 * SMALL["n_slots"]
    assert all(action.shape == (SMALL["n_uavs"], 2) for action in actions)
    for k, instance in enumerate(instances):
        replay = DisplacementActions(UavMecEnv(**SMALL))
        replay.reset(options={"instance": instance})
        info = {}
        for action in actions[k * SMALL["n_slots"] : (k + 1) * SMALL["n_slots"]]:
            info = replay.step(action)[4]
        expected = GridPriced().evaluate(UavMecEnv(**SMALL), instance, seed=0)
        assert info["episode_energy_j"] == pytest.approx(expected["episode_energy_j"], rel=1e-12)


def test_a_recipe_names_an_expert_of_its_case():
    from armait.recipes import RECIPES

    recipe = RECIPES["mec100-continuous"].with_overrides(["imitation_expert=grid-priced", "imitation_episodes=2"])
    assert recipe.imitation_expert == "grid-priced" and recipe.to_dict()["imitation_expert"] == "grid-priced"
    assert "imitation_expert" not in RECIPES["mec100-continuous"].to_dict()  # unset: recorded settings unchanged
    with pytest.raises(ValueError, match=r"imitation_expert must be one of \['greedy_move', 'grid-priced'\].*'nope'"):
        RECIPES["mec100-continuous"].with_overrides(["imitation_expert=nope"])
    with pytest.raises(ValueError, match=r"\['one_step_pricing'\] for case 'mec', got 'grid-priced'"):
        RECIPES["mec100"].with_overrides(["imitation_expert=grid-priced"])


def test_behaviour_cloning_takes_the_recipes_step_size_and_minibatch():
    """``imitation_learning_rate`` and ``imitation_batch_size`` reach Adam and the minibatches; unset, cloning keeps
    the settings ``mec100.pt`` was cloned with, and the recorded recipe keeps its old fields."""
    from armait import imitation
    from armait.recipes import RECIPES

    class Policy(th.nn.Module):
        device = th.device("cpu")

        def __init__(self) -> None:
            super().__init__()
            self.weight = th.nn.Parameter(th.zeros(1))

        def set_training_mode(self, mode: bool) -> None:
            self.train(mode)

        def get_distribution(self, batch):
            return batch["x"] * self.weight

    observations = [{"x": np.array([float(k)])} for k in range(10)]
    sizes: list[int] = []

    def loss(prediction, target):
        sizes.append(len(target))
        return (prediction - target).pow(2).sum(dim=1)

    for rate, size, moved in ((None, None, 1e-3), (0.5, 3, 0.5)):
        policy, sizes[:] = Policy(), []
        imitation.behaviour_clone(policy, observations, th.ones(10, 1), 1, 0, loss, rate, size)
        assert sizes == [imitation.BATCH_SIZE if size is None else size]
        assert policy.weight.item() == pytest.approx(moved, rel=1e-6)  # Adam's first step is the step size
    recipe = RECIPES["mec100-continuous"].with_overrides(["imitation_learning_rate=3e-3", "imitation_batch_size=64"])
    assert (recipe.imitation_learning_rate, recipe.imitation_batch_size) == (3e-3, 64)
    assert {"imitation_learning_rate": 3e-3, "imitation_batch_size": 64}.items() <= recipe.to_dict().items()
    assert not {"imitation_learning_rate", "imitation_batch_size"} & set(RECIPES["mec100-continuous"].to_dict())
    with pytest.raises(ValueError, match=r"imitation_batch_size must be an integer in \[1, 65,536\], got '1e6'"):
        RECIPES["mec100-continuous"].with_overrides(["imitation_batch_size=1e6"])
    with pytest.raises(ValueError, match=r"imitation_learning_rate"):
        RECIPES["mec100-continuous"].with_overrides(["imitation_learning_rate=2"])


def test_cloning_grid_priced_brings_the_mean_moves_to_the_experts():
    """The continuous case's warm start with ``imitation_expert=grid-priced``: after cloning, the policy's mean moves
    on the expert's own states are far closer to the expert's moves than before (squared error per slot), with the
    recipe's own step size and minibatch."""
    from armait.imitation import expert_episodes, observation_batch
    from armait.recipes import RECIPES
    from armait.scenarios.mec import CONTINUOUS_EXPERTS
    from armait.training import CASES
    from sb3_tgrpo import TGRPO

    sets = [f"env.{key}={value}" for key, value in SMALL.items()] + ["group_size=2", "n_groups=1"]
    sets += ["imitation_expert=grid-priced", "imitation_episodes=6", "imitation_steps=300"]
    sets += ["imitation_learning_rate=3e-3", "imitation_batch_size=32"]
    sets += [f"policy.{key}={value}" for key, value in TINY.items()]
    recipe = RECIPES["mec100-continuous-bc"].with_overrides(sets)
    case = CASES["mec-continuous"]
    th.manual_seed(0)
    model = TGRPO(
        "MaitPolicy", case.make_venv(recipe), policy_kwargs=recipe.policy_kwargs, seed=0, **recipe.tgrpo_arguments()
    )
    act, on_reset = CONTINUOUS_EXPERTS["grid-priced"]()
    observations, actions = expert_episodes(DisplacementActions(UavMecEnv(**SMALL)), 2, 0, act, on_reset)
    batch, targets = observation_batch(observations, model.policy.device), th.as_tensor(np.stack(actions)).flatten(1)

    def error() -> float:
        with th.no_grad():
            return float(((model.policy.get_distribution(batch).mode() - targets) ** 2).sum(dim=1).mean())

    before = error()
    case.warm_start(model, recipe, seed=0)  # episodes from seed 0: the two checked here among them
    assert error() < 0.1 * before  # about 1.3 before, 0.01 after
