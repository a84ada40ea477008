# T-GRPO hyperparameters, rl-zoo format (python train.py --algo tgrpo --env <id>; this file is the default -conf).
# Literal values only: armait.zoo.hyperparams.check_literal refuses anything rl-zoo would have to eval().
# n_envs = n_groups * group_size. An episode ends by itself (one round = one episode per env), so n_steps is an
# upper bound on the episode length.
# MaitPolicy's architecture keys (n_layers, attention_ratio, d_model, n_heads, n_decoder_layers, extractor_kwargs)
# are those of the rule for each env's scenario and N in armait_policies/architectures.yml, the file `armait plan`
# reads too; tests/test_architectures.py fails when they differ. Change the rule there, then these copies.

# Case 1 (paper Sec. IV, Table I): continuous trajectory control, N = 100 UEs, M = 4 UAVs, T = 60 slots.
# Architecture: mait-10-0.7, the rule for MEC at N <= 300 (the paper's, not measured here); continuous head,
# 4 rollouts per start.
armait/UavMec-v0:
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: MaitPolicy
  group_size: 4
  n_steps: 60
  batch_size: 480
  n_epochs: 4
  learning_rate: !!float 1e-4
  gamma: 1.0
  clip_range: 0.2
  kl_coef: 0.04
  policy_kwargs:
    n_layers: 10
    attention_ratio: 0.7
    d_model: 128
    n_heads: 8
  env_kwargs:
    n_ues: 100
    n_uavs: 4
    n_slots: 60

# Case 2 (paper Sec. V) at N = 100 IoT devices, M = 4 UAVs. Architecture: mait-cpu-6, the rule for data collection
# up to N = 500 (the 6-layer CPU-sized model of the shipped planners), on the env's 3 static node
# features; masked discrete head (the policy reads obs["action_mask"]), 8 rollouts per start.
armait/UavDataCollection-v0:
  n_envs: 16
  n_timesteps: !!float 2e6
  policy: MaitPolicy
  group_size: 8
  n_steps: 104        # n_devices + n_uavs: the longest possible episode
  batch_size: 512
  n_epochs: 4
  learning_rate: !!float 1e-4
  gamma: 1.0
  clip_range: 0.2
  kl_coef: 0.04
  policy_kwargs:
    n_layers: 6
    attention_ratio: 1.0
    d_model: 128
    n_heads: 8
    n_decoder_layers: 1
    extractor_kwargs:
      locate_agents: true
      node_state: mask
    static_node_features: 3
  env_kwargs:
    n_devices: 100
    max_devices: 100
    n_uavs: 4

# Case 2 at the paper's scale (Table IV: N = 500). rl-zoo keys hyperparameters by env id, so the second scale is
# a second id of the same env, registered by armait.zoo.registry with these env_kwargs as its defaults. The rule
# gives mait-cpu-6 here too (the paper's own stack for this case is mait-15-0.3).
armait/UavDataCollection500-v0:
  n_envs: 8
  n_timesteps: !!float 4e6
  policy: MaitPolicy
  group_size: 8
  n_steps: 504
  batch_size: 1024
  n_epochs: 4
  learning_rate: !!float 1e-4
  gamma: 1.0
  clip_range: 0.2
  kl_coef: 0.04
  policy_kwargs:
    n_layers: 6
    attention_ratio: 1.0
    d_model: 128
    n_heads: 8
    n_decoder_layers: 1
    extractor_kwargs:
      locate_agents: true
      node_state: mask
    static_node_features: 3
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
