# PPO hyperparameters for the PUBA envs, in RL-Zoo3's format (`rl_zoo3.train` reads it too).
# Episodes are 50 steps (the paper's horizon), so gamma 0.98 (~50-step horizon) and rollouts
# of 64 steps x 64 envs = 4096 samples per update. The envs run as one batched
# PubaSB3VecEnv, so n_envs costs one model call per step, not 64 processes.
Puba-Reach-v0:
  n_envs: 64
  n_timesteps: 3000000
  policy: 'MlpPolicy'
  n_steps: 64
  batch_size: 1024
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: lin_5.0e-4
  ent_coef: 0.0
  clip_range: 0.2
  n_epochs: 10
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=dict(pi=[128, 128], vf=[128, 128]), log_std_init=-1.0)"
  normalize: true
  env_kwargs: {}

# Track trains with random pushes on the waist so that the policy recovers from the paper's
# perturbation (an impulse torque on the waist, t = 20..30). The task weight is 0.01 (env
# default 0.005): tracking is judged in pixels, and at 400k steps this tracked to 8.5 px where
# the defaults were at 12.9 px. The control weight is 0.04 (default 0.02): with 0.01 the policy
# used large neck torques that the learned model answers by letting the nose drift from the
# head (median change of the nose-head distance over 50 steps 6.7 px; 2.8 px with 0.04, for a
# wrist error of 3.20 instead of 2.89 px; measured on an earlier hidden-256 dynamics model,
# 2.3 px on the shipped one).
Puba-Track-v0:
  n_envs: 64
  n_timesteps: 4000000
  policy: 'MlpPolicy'
  n_steps: 64
  batch_size: 1024
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: lin_5.0e-4
  ent_coef: 0.0
  clip_range: 0.2
  n_epochs: 10
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[256, 256]), log_std_init=-1.0)"
  normalize: true
  env_kwargs:
    w_task: 0.01
    w_ctrl: 0.04
    random_push:
      prob: 0.5
      magnitude: [75.0, 225.0]
      duration: [5, 15]
      start: [5, 35]
      joints: [waist_lateral, waist_lateral, waist_twist, waist_flex]
