# A2C baselines, rl-zoo format (Case 1: the MAIT policy; the other envs: SB3's plain MLP over the flattened Dict observation).
armait/UavMec-v0:
  # Case 1 with displacement actions (as tgrpo.yml) and the MAIT policy of ppo.yml (a critic on the pooled
  # features); SB3's A2C update, 10 slots of 256 episodes per update, at T-GRPO's discount.
  n_envs: 256
  n_timesteps: !!float 5e6
  policy: armait_policies.policies.MaitPolicy
  architecture: mait-10-0.7
  env_wrapper: armait_envs.mec_actions.DisplacementActions
  n_steps: 10
  learning_rate: !!float 7e-4
  gamma: 0.7
  gae_lambda: 0.95
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs:
    log_std_init: -1.0
  env_kwargs:
    n_ues: 100
    n_uavs: 4
    n_slots: 60

armait/UavDataCollection-v0:
  n_envs: 16
  n_timesteps: !!float 2e6
  policy: MultiInputPolicy
  n_steps: 16
  learning_rate: !!float 3e-4
  gamma: 1.0
  gae_lambda: 0.95
  ent_coef: 0.01
  policy_kwargs:
    net_arch:
      pi: [256, 256]
      vf: [256, 256]
  env_kwargs:
    n_devices: 100
    max_devices: 100
    n_uavs: 4

armait/UavDataCollection500-v0:
  n_envs: 8
  n_timesteps: !!float 4e6
  policy: MultiInputPolicy
  n_steps: 32
  learning_rate: !!float 3e-4
  gamma: 1.0
  gae_lambda: 0.95
  ent_coef: 0.01
  policy_kwargs:
    net_arch:
      pi: [512, 512]
      vf: [512, 512]
  env_kwargs:
    n_devices: 500
    max_devices: 500
    n_uavs: 4

highway-fast-v0:
  n_envs: 8
  n_timesteps: !!float 2e5
  policy: MlpPolicy
  n_steps: 16
  learning_rate: !!float 5e-4
  gamma: 0.8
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
