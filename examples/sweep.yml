# A benchmark sweep for puba-sweep: PPO, SAC and TD3 on both envs, 10 seeds each (60 trials
# of 1M env steps), trained on the learned model and scored on it and on MuJoCo physics.
#
#     puba-sweep examples/sweep.yml --out runs/sweeps                    # this machine
#     puba-sweep examples/sweep.yml --address auto --out /shared/sweeps  # a Ray cluster
#
# docs/ray.md estimates its wall time on N nodes from benchmarks/bench_ray.py's figures.
name: algos-10-seeds
envs: [Puba-Reach-v0, Puba-Track-v0]
algos: [ppo, sac, td3]
seeds: 10
dynamics: [learned]
timesteps: 1000000
report_every: 100000        # a curve point and a checkpoint every 100k steps
n_envs: 16
curve_episodes: 64
score_episodes: 200
resources:
  cpus_per_trial: 1         # one trial per core: the batched env and the small networks
  torch_threads: 1          # gain nothing from more threads, and lose to contention
  env_threads: 1
hyperparams:
  ppo: {n_steps: 256}       # 256 x 16 envs = the shipped config's 4096 samples per update
  sac: {learning_starts: 10000, gradient_steps: 4}
  td3: {learning_starts: 10000, gradient_steps: 4}
