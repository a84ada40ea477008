# A2C baselines, rl-zoo format, with SB3's plain MLP over the flattened Dict observation (MultiInputPolicy).
armait/UavMec-v0:
  n_envs: 8
  n_timesteps: !!float 1e6
  policy: MultiInputPolicy
  n_steps: 20
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.0
  policy_kwargs:
    net_arch:
      pi: [256, 256]
      vf: [256, 256]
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
