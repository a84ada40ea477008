# The one source of armait's training configurations: the learned planners' recipes (`armait train-planner --recipe
# NAME`, armait.recipes.RECIPES) with the T-GRPO arguments each case trains with, and the budgets of `armait
# reproduce` at each scale (armait.experiments.budgets). armait.configuration reads and validates it; a malformed
# entry raises a ValueError that names the field. The models are named, not copied: `architecture:` is a name of
# armait_policies/architectures.yml. zoo_configs/tgrpo.yml and the `kind: training` rules of
# rag/knowledge/tgrpo_training.md are checked against this file (tests/test_configuration.py). Change a setting
# here, after measuring it, and nowhere else.
#
# tgrpo: named profiles of TGRPO keyword arguments; every recipe takes the profile its training case names
#   (armait.scenarios.TrainingCase.tgrpo_profile), and its `tgrpo_kwargs` win. The group size, the horizon, the step
#   size and the shared-start check follow from the recipe's own fields.
# templates: YAML anchors the recipes merge (`<<: *name`); nothing reads the section itself.
# recipes: name -> armait.recipes.Recipe fields, with `architecture` (the MaitPolicy model) and `policy_kwargs`
#   (MaitPolicy arguments over the architecture's; an `extractor_kwargs` mapping is merged into the architecture's)
#   in place of the recipe's whole policy_kwargs. The env's static node features come from the env class.
# budgets: experiment -> scale (smoke, quick, default, paper) -> the fields of that experiment's budget dataclass.

tgrpo:
  # Routes: POMO's distinct first stops; one epoch on the whole round, every episode's return undiscounted.
  distinct-starts:
    batch_size: null
    n_epochs: 1
    gamma: 1.0
    distinct_first_actions: true
    process: false
    loss_aggregation: token
    max_grad_norm: 1.0
    kl_coef: 0.0
  # Slots: a slot's energy is known at every step of a trajectory, so Case 1 takes process supervision against
  # per-step group baselines instead (one first move is not a different start).
  process-supervision:
    batch_size: null
    n_epochs: 1
    gamma: 1.0
    distinct_first_actions: false
    process: reward_to_go
    loss_aggregation: token
    max_grad_norm: 1.0
    kl_coef: 0.0

templates:
  # Case 2 from scratch: G = 50 rollouts of 4 instances a round, each member's first stop forced distinct; at N = 50
  # these all-starts groups (G = N) learned fastest of the group layouts measured (docs/log/benchmarks.md, "Learned
  # planner: recipe sweeps").
  data-collection: &data-collection
    case: data_collection
    group_size: 50
    n_groups: 4
    learning_rate: 1.0e-3
    n_validation: 10
  # A fine-tune stage (M = 4) from an earlier stage's planner, its step size falling linearly to 1e-5.
  annealed: &annealed
    <<: *data-collection
    learning_rate: 2.0e-4
    final_learning_rate: 1.0e-5
  # One sweep sector of a uniform instance of 500 to 5,000 devices, flown by one UAV as armait.decomposition flies
  # it; 192 token slots hold every sector (120 to 185 devices).
  sectors: &sectors
    <<: *annealed
    env_kwargs: {n_devices: 192, n_uavs: 1, layout: sectors}
    decay_timesteps: 8_000_000

# Every recipe here is shipped or recorded: a shipped checkpoint's, or one whose run's state is kept in
# training_state/<name>_state.json (or whose next run docs/scale.md records), with its command in docs/pretrained.md,
# docs/benchmarks.md (docs/log/benchmarks.md) or docs/scale.md. What each run found is in docs/log/recipes.md.
recipes:
  # Shipped: dc50.pt, and with dc100-l6 and dc200-l6, dc100.pt and dc200.pt (the 6-layer curriculum over N).
  dc50-l6:
    <<: *data-collection
    env_kwargs: {n_devices: 50, n_uavs: 4}
    final_learning_rate: 1.0e-5
    decay_timesteps: 30_000_000
    architecture: mait-cpu-6
  dc100-l6:
    <<: *annealed
    env_kwargs: {n_devices: 100, n_uavs: 4}
    decay_timesteps: 14_000_000
    init_from: runs/dc50-l6/planner.pt
    architecture: mait-cpu-6
  dc200-l6:
    <<: *annealed
    env_kwargs: {n_devices: 200, n_uavs: 4}
    decay_timesteps: 2_000_000
    init_from: runs/dc100-l6/planner.pt
    architecture: mait-cpu-6
  # Recorded, not shipped: the MAIT hybrid mait-cpu-6-h67 on the same curriculum (stage 1 run; stages 2 and 3 are the
  # next runs docs/scale.md records).
  dc50-h67:
    <<: *data-collection
    env_kwargs: {n_devices: 50, n_uavs: 4}
    final_learning_rate: 1.0e-5
    decay_timesteps: 30_000_000
    architecture: mait-cpu-6-h67
  dc100-h67:
    <<: *annealed
    env_kwargs: {n_devices: 100, n_uavs: 4}
    decay_timesteps: 14_000_000
    init_from: runs/dc50-h67/planner.pt
    architecture: mait-cpu-6-h67
  dc200-h67:
    <<: *annealed
    env_kwargs: {n_devices: 200, n_uavs: 4}
    decay_timesteps: 2_000_000
    init_from: runs/dc100-h67/planner.pt
    architecture: mait-cpu-6-h67
  # Recorded, not shipped: the paper's Case 2 layer mix (15 layers, 30 % attention) on the shipped N = 50 stage, at
  # a quarter of its step size (at 1e-3 and at 5e-4 the pointer's logits sat at the tanh clipping; docs/scale.md).
  dc50-p15:
    <<: *data-collection
    env_kwargs: {n_devices: 50, n_uavs: 4}
    learning_rate: 2.5e-4
    final_learning_rate: 1.0e-5
    decay_timesteps: 30_000_000
    architecture: mait-cpu-15-0.3
  # The sector planners: the N = 200 planners fine-tuned on the sweep sectors they plan above N = 200 (one UAV per
  # sector, armait_envs.sectors.SectorSampler), the distance prior of dc200.pt kept in.
  dcsec-l6:
    <<: *sectors
    init_from: armait/checkpoints/dc200.pt
    architecture: mait-cpu-6
    policy_kwargs: {distance_bias: 3.0}
  # The shipped dcsec.pt trained on: a second sector fine-tune on other sectors (seed 1), from 1e-4 (docs/scale.md).
  dcsec2-l6:
    <<: *sectors
    learning_rate: 1.0e-4
    decay_timesteps: 8_000_000
    init_from: armait/checkpoints/dcsec.pt
    architecture: mait-cpu-6
    policy_kwargs: {distance_bias: 3.0}
  dcsec-h67:
    <<: *sectors
    init_from: runs/dc200-h67/planner.pt
    architecture: mait-cpu-6-h67
    policy_kwargs: {distance_bias: 3.0}
  # Recorded, not shipped: the 6-layer planners fine-tuned with the distance prior trained in.
  dc50-dar:
    <<: *annealed
    env_kwargs: {n_devices: 50, n_uavs: 4}
    learning_rate: 1.0e-4
    decay_timesteps: 12_000_000
    init_from: runs/dc50-l6/planner.pt
    architecture: mait-cpu-6
    policy_kwargs: {distance_bias: 1.0}
  dc100-dar:
    <<: *annealed
    env_kwargs: {n_devices: 100, n_uavs: 4}
    learning_rate: 1.0e-4
    decay_timesteps: 5_000_000
    init_from: runs/dc100-l6/planner.pt
    architecture: mait-cpu-6
    policy_kwargs: {distance_bias: 1.0}
  # Recorded, not shipped: the 6-layer planners grown to 8 layers.
  dc50-l8:
    <<: *annealed
    env_kwargs: {n_devices: 50, n_uavs: 4}
    decay_timesteps: 8_000_000
    init_from: runs/dc50-l6/planner.pt
    architecture: mait-cpu-8
  dc100-l8:
    <<: *annealed
    env_kwargs: {n_devices: 100, n_uavs: 4}
    decay_timesteps: 4_000_000
    init_from: runs/dc100-l6/planner.pt
    architecture: mait-cpu-8
  # Recorded, not shipped: 10 layers from scratch, at half the 6-layer rate (at 1e-3 it did not learn).
  dc50-l10:
    <<: *data-collection
    env_kwargs: {n_devices: 50, n_uavs: 4}
    learning_rate: 5.0e-4
    final_learning_rate: 1.0e-5
    decay_timesteps: 26_000_000
    architecture: mait-cpu-10
  # Recorded, not shipped: dc50-l6 annealed again with twice the instances per round.
  dc50-l6-anneal:
    <<: *annealed
    env_kwargs: {n_devices: 50, n_uavs: 4}
    learning_rate: 1.0e-4
    n_groups: 8
    decay_timesteps: 8_000_000
    init_from: runs/dc50-l6/planner.pt
    architecture: mait-cpu-6
  # Recorded: the replaced 3-layer planners (mait-cpu), stage 1 at N = 50 from scratch.
  dc50-base:
    <<: *data-collection
    env_kwargs: {n_devices: 50, n_uavs: 4}
    architecture: mait-cpu
  # Stage 2 of the 3-layer planners at N = 50.
  dc50:
    <<: *data-collection
    env_kwargs: {n_devices: 50, n_uavs: 4}
    learning_rate: 2.0e-4
    init_from: runs/dc50-base/planner.pt
    architecture: mait-cpu
  # Stage 2 at N = 100, from stage 1 (a curriculum over N).
  dc100:
    <<: *data-collection
    env_kwargs: {n_devices: 100, n_uavs: 4}
    learning_rate: 2.0e-4
    init_from: runs/dc50-base/planner.pt
    architecture: mait-cpu
  # Stage 3: each stage-2 planner annealed with twice the instances per round.
  dc50-anneal:
    <<: *annealed
    env_kwargs: {n_devices: 50, n_uavs: 4}
    n_groups: 8
    decay_timesteps: 6_000_000
    init_from: runs/dc50/planner.pt
    architecture: mait-cpu
  dc100-anneal:
    <<: *annealed
    env_kwargs: {n_devices: 100, n_uavs: 4}
    n_groups: 8
    decay_timesteps: 9_000_000
    init_from: runs/dc100/planner.pt
    architecture: mait-cpu
  # Recorded, not shipped: a longer stage 4 with more instances per update.
  dc50-long:
    <<: *annealed
    env_kwargs: {n_devices: 50, n_uavs: 4}
    learning_rate: 1.0e-4
    n_groups: 16
    decay_timesteps: 36_000_000
    init_from: runs/dc50-anneal/planner.pt
    architecture: mait-cpu
  # N = 200 from the 3-layer N = 100 planner: the smallest N whose best plans fly two tours.
  dc200:
    <<: *annealed
    env_kwargs: {n_devices: 200, n_uavs: 4}
    decay_timesteps: 2_000_000
    init_from: runs/dc100/planner.pt
    architecture: mait-cpu
  # N = 500 (three tours), from the N = 200 planner.
  dc500:
    <<: *annealed
    env_kwargs: {n_devices: 500, n_uavs: 4}
    learning_rate: 1.0e-4
    n_groups: 2
    decay_timesteps: 4_000_000
    init_from: runs/dc200/planner.pt
    architecture: mait-cpu
  # Shipped: mec100.pt, Case 1 move choice: the pricing expert cloned, then T-GRPO with G = 8 rollouts of 4 instances
  # a round. Candidate tokens change at every decision, so every feature is encoded at every step (per_step).
  mec100:
    case: mec
    env_kwargs: {n_ues: 100, n_uavs: 4, n_slots: 60}
    group_size: 8
    n_groups: 4
    learning_rate: 1.0e-4
    n_validation: 10
    imitation_episodes: 40
    architecture: mait-mec-moves
    policy_kwargs: {encoding: per_step}
  # Shipped: mec100-continuous.pt, Case 1 in the paper's action space (T-GRPO from scratch): G = 16 rollouts of 16
  # instances a round, exploring with a pre-tanh std of e^-1 around a mean that starts at hovering. Its decoder
  # layers train through torch.compile (the minibatches are balanced, so they hold equal instance blocks).
  mec100-continuous: &mec-continuous
    case: mec-continuous
    env_kwargs: {n_ues: 100, n_uavs: 4, n_slots: 60}
    group_size: 16
    n_groups: 16
    learning_rate: 1.0e-3
    n_validation: 10
    architecture: mait-mec-continuous
    policy_kwargs: {log_std_init: -1.0, extractor_kwargs: {compile_decoder: true}}
    tgrpo_kwargs: {batch_size: 2048, n_epochs: 2, gamma: 0.7, balanced_batches: true}
  # Recorded, not shipped (issue 36): grid-priced's moves cloned into the continuous policy (300 episodes, 18,000
  # slots), then T-GRPO from the clone at a tenth of the step size. cloned.pt is the cloning-only ablation row.
  mec100-continuous-bc:
    <<: *mec-continuous
    learning_rate: 1.0e-4
    imitation_expert: grid-priced
    imitation_episodes: 300
    imitation_steps: 4000
    imitation_learning_rate: 3.0e-3
    imitation_batch_size: 64

budgets:
  # Table V and the storage figure (Case 2, armait.experiments.routing): the training size and budget, the
  # evaluation size and instances, the anchors' search time, and the rough costs the time estimate uses (training env
  # steps/s and seconds per greedy decode at eval_n, measured on the 2-core machine while it was shared; paper:
  # extrapolated).
  routing:
    smoke:
      train_n: 6
      group_size: 6
      n_groups: 2
      n_layers: 1
      timesteps: 240
      chunk: 120
      n_validation: 1
      validation_pyvrp_s: 0.05
      eval_n: 12
      n_instances: 1
      pyvrp_s: 0.1
      storage_paper_mb: [340.0]
      storage_binding_mb: [4.0]
      storage_instances: 1
      storage_pyvrp_s: 0.1
      steps_per_s: 1000.0
      decode_s: 0.1
    quick:
      train_n: 20
      group_size: 20
      n_groups: 4
      n_layers: 3
      timesteps: 100_000
      chunk: 50_000
      n_validation: 2
      validation_pyvrp_s: 0.5
      eval_n: 500
      n_instances: 5
      pyvrp_s: 5.0
      storage_paper_mb: [340.0, 512.0]
      storage_binding_mb: [110.0, 150.0, 200.0]
      storage_instances: 2
      storage_pyvrp_s: 2.0
      steps_per_s: 4000.0
      decode_s: 0.8
    default:
      train_n: 200
      group_size: 50
      n_groups: 4
      n_layers: 3
      timesteps: 1_200_000
      chunk: 200_000
      n_validation: 5
      validation_pyvrp_s: 2.0
      eval_n: 500
      n_instances: 20
      pyvrp_s: 30.0
      storage_paper_mb: [340.0, 383.0, 426.0, 469.0, 512.0]
      storage_binding_mb: [110.0, 125.0, 150.0, 175.0, 200.0]
      storage_instances: 5
      storage_pyvrp_s: 10.0
      steps_per_s: 2500.0
      decode_s: 0.8
    paper:
      train_n: 500
      group_size: 8
      n_groups: 8
      n_layers: 15
      timesteps: 4_000_000
      chunk: 200_000
      n_validation: 5
      validation_pyvrp_s: 5.0
      eval_n: 500
      n_instances: 20
      pyvrp_s: 30.0
      storage_paper_mb: [340.0, 383.0, 426.0, 469.0, 512.0]
      storage_binding_mb: [110.0, 125.0, 150.0, 175.0, 200.0]
      storage_instances: 20
      storage_pyvrp_s: 30.0
      steps_per_s: 100.0
      decode_s: 8.0
  # Tables II and III (Case 1, armait.experiments.control), one budget for both: Table III's T-GRPO run is Table
  # II's MAIT-1 run. Every method shares the budget's MAIT (the paper's is mait-10-0.7: 10 layers, d = 128); the
  # default's, mait-mec-continuous-4, is the shipped continuous planner's model with four encoder layers. Methods take
  # `timesteps` (multiples of one round of the rl-zoo configs, 256 episodes x 60 slots = 15,360 steps); `on_policy`
  # and `off_policy` replace settings of the configs (n_envs included) where the budget is smaller than a config's
  # round. `timesteps_of` gives fewer steps to the algorithms whose steps cost far more on this CPU, so that a run
  # takes 10 to 20 min as T-GRPO's and A2C's do: one gradient step of DDPG or SAC runs the MAIT extractors of actor,
  # critic and targets six times (about 0.9 s on 64 samples with two runs sharing the cores; 640 steps in 10,240 env
  # steps), and PPO took about 15 min per 261,120 steps against T-GRPO's 3.5 min and A2C's 7 min (measured, not
  # profiled).
  control:
    smoke:
      env: {n_ues: 8, n_uavs: 2, n_slots: 4}
      architecture: mait-32-2
      encoder_kwargs: {mamba_headdim: 16, chunk_size: 8, d_state: 8}
      timesteps: 64
      chunk: 32
      n_instances: 1
      learning_starts: 8
      on_policy: {n_envs: 8, n_steps: 4, batch_size: 32, group_size: 4}
      off_policy: {n_envs: 2, batch_size: 16, train_freq: 4}
      steps_per_s: {on_policy: 100.0, off_policy: 20.0}
    quick:
      env: {n_ues: 100, n_uavs: 4, n_slots: 60}
      architecture: mait-64-3-0.7
      timesteps: 7_680
      chunk: 3_840
      n_instances: 2
      learning_starts: 480
      on_policy: {n_envs: 64, batch_size: 960}
      off_policy: {batch_size: 64, train_freq: 2}
      timesteps_of: {DDPG: 1_920, SAC: 1_920}
      steps_per_s: {on_policy: 800.0, off_policy: 40.0}
    default:
      env: {n_ues: 100, n_uavs: 4, n_slots: 60}
      architecture: mait-mec-continuous-4
      timesteps: 783_360
      chunk: 261_120
      n_instances: 5
      learning_starts: 1_000
      off_policy: {batch_size: 64}
      timesteps_of: {DDPG: 10_240, SAC: 10_240, PPO: 261_120}
      steps_per_s: {on_policy: 1300.0, off_policy: 18.0}
    paper:
      env: {n_ues: 100, n_uavs: 4, n_slots: 60}
      architecture: mait-10-0.7
      timesteps: 998_400
      chunk: 76_800
      n_instances: 10
      learning_starts: 1_000
      steps_per_s: {on_policy: 40.0, off_policy: 1.5}
  # The highway-env benchmark (armait.experiments.control), in multiples of 1,024 env steps (one rollout of the PPO
  # config, 8 envs x 128). The env runs at about 33 steps/s here (two units at a time), so the default budget is far
  # below the rl-zoo config's 200k steps (--paper-scale).
  highway:
    smoke: {timesteps: 64, chunk: 32, n_episodes: 1, steps_per_s: 30.0}
    quick: {timesteps: 2_048, chunk: 1_024, n_episodes: 5, steps_per_s: 40.0}
    default: {timesteps: 40_960, chunk: 10_240, n_episodes: 20, steps_per_s: 33.0}
    paper: {timesteps: 200_000, chunk: 20_000, n_episodes: 50, steps_per_s: 40.0}
