# PPO baselines, rl-zoo format. The same MAIT encoder as T-GRPO, with a critic, so a comparison isolates the
# algorithm. PPO itself knows no action mask, but MaitPolicy applies the observation's action_mask in its
# distribution, so it never picks a masked stop (an MlpPolicy can; the env then counts an invalid action and
# returns that UAV to the depot).
# The MaitPolicy architecture is named (`architecture:`) from the rule of armait_policies/architectures.yml for each
# env's scenario and N, as in tgrpo.yml (tests/test_architectures.py checks it): mait-10-0.7 for MEC at N = 100,
# mait-cpu-6 for data collection. The static node features come from the env.
armait/UavMec-v0:
  # Case 1 with displacement actions (as tgrpo.yml), T-GRPO's rollout, step size, discount and minibatches, so
  # that Table III compares a learned critic with T-GRPO's group baseline.
  n_envs: 256
  n_timesteps: !!float 5e6
  policy: armait_policies.policies.MaitPolicy
  architecture: mait-10-0.7
  env_wrapper: armait_envs.mec_actions.DisplacementActions
  n_steps: 60
  batch_size: 2048
  n_epochs: 2
  learning_rate: !!float 1e-3
  gamma: 0.7
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 1.0
  policy_kwargs:
    log_std_init: -1.0
  env_kwargs:
    n_ues: 100
    n_uavs: 4
    n_slots: 60

armait/UavDataCollection-v0:
  n_envs: 16
  n_timesteps: !!float 2e6
  policy: armait_policies.policies.MaitPolicy
  architecture: mait-cpu-6
  n_steps: 128
  batch_size: 512
  n_epochs: 4
  learning_rate: !!float 1e-4
  gamma: 1.0
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.01
  env_kwargs:
    n_devices: 100
    max_devices: 100
    n_uavs: 4

armait/UavDataCollection500-v0:
  n_envs: 8
  n_timesteps: !!float 4e6
  policy: armait_policies.policies.MaitPolicy
  architecture: mait-cpu-6
  n_steps: 512
  batch_size: 1024
  n_epochs: 4
  learning_rate: !!float 1e-4
  gamma: 1.0
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.01
  env_kwargs:
    n_devices: 500
    max_devices: 500
    n_uavs: 4

highway-fast-v0:
  n_envs: 8
  n_timesteps: !!float 2e5
  policy: MlpPolicy
  n_steps: 128
  batch_size: 64
  n_epochs: 10
  learning_rate: !!float 5e-4
  gamma: 0.8
  gae_lambda: 0.95
  clip_range: 0.2
  policy_kwargs:
    net_arch:
      pi: [256, 256]
      vf: [256, 256]
  env_kwargs:
    config:
      observation:
        type: Kinematics
        vehicles_count: 10
        features: [presence, x, y, vx, vy]
        normalize: true
        absolute: false
