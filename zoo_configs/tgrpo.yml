# T-GRPO hyperparameters, rl-zoo format (python train.py --algo tgrpo --env <id>; this file is the default -conf).
# Literal values only: armait.zoo.hyperparams.check_literal refuses anything rl-zoo would have to eval().
# n_envs = n_groups * group_size: one round is one episode per env.
# `architecture:` names MaitPolicy's architecture in armait_policies/architectures.yml, the rule `armait plan` reads
# too (armait.zoo.hyperparams.resolve_section lays it under policy_kwargs; tests/test_architectures.py checks that it
# is the rule's for each env's scenario and N). Env facts are not written here: the static node features come from
# the env class, and T-GRPO takes its horizon (n_steps) from the env's longest episode.

# Case 1 (paper Sec. IV, Table I): continuous trajectory control, N = 100 UEs, M = 4 UAVs, T = 60 slots, each UAV's
# heading and distance given as a displacement in the unit disc whose zero hovers
# (armait_envs.mec_actions.DisplacementActions, the geofenced parametrisation of eqs. (5)-(9), docs/mec.md). The recipe of the shipped continuous planner
# (armait.recipes mec100-continuous): G = 16 rollouts of 16 instances a round, per-slot group baselines (process
# supervision on rewards to go, gamma 0.7), 2 epochs of 2,048-slot minibatches, token-mean loss, no KL term.
# Architecture: mait-10-0.7, the rule for MEC at N <= 300 (the paper's, not measured here); `armait reproduce table2`
# and `table3` run these settings with their budget's MAIT. What rl-zoo cannot take over: the batched
# armait_envs.mec_batched.MecVecEnv (rl-zoo steps one env per member).
armait/UavMec-v0:
  n_envs: 256
  n_timesteps: !!float 5e6
  policy: MaitPolicy
  architecture: mait-10-0.7
  env_wrapper: armait_envs.mec_actions.DisplacementActions
  group_size: 16
  batch_size: 2048
  n_epochs: 2
  learning_rate: !!float 1e-3
  gamma: 0.7
  process: reward_to_go
  loss_aggregation: token
  max_grad_norm: 1.0
  kl_coef: 0.0
  policy_kwargs:
    log_std_init: -1.0
  env_kwargs:
    n_ues: 100
    n_uavs: 4
    n_slots: 60

# Case 2 (paper Sec. V) at N = 100 IoT devices, M = 4 UAVs: the shipped planners' recipe (armait.recipes dc50-l6,
# run here at N = 100 from scratch, at its starting step size): G = 50 rollouts of 4 instances a round, each member's
# first stop forced distinct (POMO), one epoch on the whole round, token-mean loss, no KL term. Architecture:
# mait-cpu-6, the rule for data collection up to N = 500 (the 6-layer model of the shipped planners); masked discrete
# head (the policy reads obs["action_mask"]). What rl-zoo cannot take over from `armait train-planner`: the step size
# schedule, the validation curve and the batched env (rl-zoo steps one env per member, about 1,250 steps/s here).
armait/UavDataCollection-v0:
  n_envs: 200
  n_timesteps: !!float 2e6
  policy: MaitPolicy
  architecture: mait-cpu-6
  group_size: 50
  batch_size: null        # the whole round
  n_epochs: 1
  learning_rate: !!float 1e-3
  gamma: 1.0
  kl_coef: 0.0
  max_grad_norm: 1.0
  distinct_first_actions: true
  loss_aggregation: token
  env_kwargs:
    n_devices: 100
    max_devices: 100
    n_uavs: 4

# Case 2 at the paper's scale (Table IV: N = 500). rl-zoo keys hyperparameters by env id, so the second scale is
# a second id of the same env, registered by armait.zoo.registry with these env_kwargs as its defaults. The same
# recipe with 2 instances a round, as the shipped N = 500 stage (dc500); the rule gives mait-cpu-6 here too (the
# paper's own stack for this case is mait-15-0.3).
armait/UavDataCollection500-v0:
  n_envs: 100
  n_timesteps: !!float 4e6
  policy: MaitPolicy
  architecture: mait-cpu-6
  group_size: 50
  batch_size: null        # the whole round
  n_epochs: 1
  learning_rate: !!float 1e-3
  gamma: 1.0
  kl_coef: 0.0
  max_grad_norm: 1.0
  distinct_first_actions: true
  loss_aggregation: token
  env_kwargs:
    n_devices: 500
    max_devices: 500
    n_uavs: 4

# highway-env with the Kinematics observation: one token per vehicle (presence, x, y, vx, vy; row 0 is the ego
# vehicle), the token Box that MAIT reads directly. Discrete meta-actions. A small fleet of tokens: attention-heavy.
# Not a UAV scenario, so no rule of armait_policies/architectures.yml covers it: a small model of its own.
highway-fast-v0:
  n_envs: 8
  n_timesteps: !!float 2e5
  policy: MaitPolicy
  group_size: 4
  n_steps: 30         # highway-fast-v0 lasts 30 policy steps
  batch_size: 240
  n_epochs: 4
  learning_rate: !!float 3e-4
  gamma: 0.99
  clip_range: 0.2
  kl_coef: 0.04
  policy_kwargs:
    n_layers: 4
    attention_ratio: 0.7
    d_model: 64
    n_heads: 4
  env_kwargs:
    config:
      observation:
        type: Kinematics
        vehicles_count: 10
        features: [presence, x, y, vx, vy]
        normalize: true
        absolute: false
