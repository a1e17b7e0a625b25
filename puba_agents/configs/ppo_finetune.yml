# PPO fine-tuning on MuJoCo physics of policies taught by puba-distill, in RL-Zoo3's format.
# Used with --resume STUDENT/model.zip --dynamics mujoco --value-warmup 1000000
# --freeze-obs-stats: a student has no trained value function and its layers were fitted to
# its own observation statistics (without these two, 1M steps left the Track student at 46 %
# success on MuJoCo from 64.5 %). The learning rate is a third of the training config's, the
# start being good already. Reach trains with the same random waist pushes as Track, so that
# the person it animates recovers from a push.
Puba-Reach-v0:
  batch_size: 1024
  clip_range: 0.2
  ent_coef: 0.0
  env_kwargs:
    random_push:
      duration:
      - 5
      - 15
      joints:
      - waist_lateral
      - waist_lateral
      - waist_twist
      - waist_flex
      magnitude:
      - 75.0
      - 225.0
      prob: 0.5
      start:
      - 5
      - 35
  gae_lambda: 0.95
  gamma: 0.98
  learning_rate: lin_1.5e-4
  max_grad_norm: 0.5
  n_envs: 64
  n_epochs: 10
  n_steps: 64
  n_timesteps: 8000000
  normalize: true
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=dict(pi=[128, 128], vf=[128, 128]), log_std_init=-1.0)

Puba-Track-v0:
  batch_size: 1024
  clip_range: 0.2
  ent_coef: 0.0
  env_kwargs:
    random_push:
      duration:
      - 5
      - 15
      joints:
      - waist_lateral
      - waist_lateral
      - waist_twist
      - waist_flex
      magnitude:
      - 75.0
      - 225.0
      prob: 0.5
      start:
      - 5
      - 35
    w_ctrl: 0.04
    w_task: 0.01
  gae_lambda: 0.95
  gamma: 0.98
  learning_rate: lin_1.5e-4
  max_grad_norm: 0.5
  n_envs: 64
  n_epochs: 10
  n_steps: 64
  n_timesteps: 6000000
  normalize: true
  policy: MlpPolicy
  policy_kwargs: dict(net_arch=dict(pi=[256, 256], vf=[256, 256]), log_std_init=-1.0)
