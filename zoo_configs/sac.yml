# SAC baseline, rl-zoo format. Box actions only: the continuous MEC env (Case 1). The discrete data-collection
# env and highway-env's meta-actions are out of SAC's reach.
armait/UavMec-v0:
  # Case 1 with displacement actions (as tgrpo.yml), 16 episodes stepped at a time, at T-GRPO's discount.
  n_envs: 16
  n_timesteps: !!float 5e5
  policy: MultiInputPolicy
  env_wrapper: armait_envs.mec_actions.DisplacementActions
  learning_rate: !!float 3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.7
  tau: 0.005
  train_freq: 1
  gradient_steps: 1
  policy_kwargs:
    net_arch: [256, 256]
  env_kwargs:
    n_ues: 100
    n_uavs: 4
    n_slots: 60
