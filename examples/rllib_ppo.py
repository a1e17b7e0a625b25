"""Train RLlib's PPO (its new API stack) on Puba-Reach-v0 and Puba-Track-v0 on a local Ray.

The envs reach RLlib through `ray.tune.registry.register_env`: the creator below returns a
single env, or, when RLlib asks for a vector of `num_envs` (it does with
`gym_env_vectorize_mode="vector_entry_point"`), PUBA's native vector env, which steps all
sub-envs in one batched dynamics-model call. Each iteration logs the mean episode return
and length of the episodes sampled; then the algorithm is checkpointed, rebuilt from the
checkpoint, and trained one iteration more.

What works (checked with Ray 2.61, gymnasium 1.4, torch 2.13 CPU, both envs):

* the new API stack's `PPOConfig().environment(...).env_runners(...).training(...)`,
  `build_algo()`, `train()`;
* env runners: `num_env_runners=1` and more (each a Ray actor with its own envs; 0 samples
  in the driver);
* vector sub-environments: `num_envs_per_env_runner=N` with gymnasium's "sync" vector of N
  single envs, or with "vector_entry_point", PUBA's batched vector env (next-step
  autoreset, which RLlib's env runner handles: episodes of at most 50 steps, shorter where
  Track's person falls);
* checkpoint and restore: `algo.save(dir)`, `Algorithm.from_checkpoint(dir)`; the restored
  algorithm goes on from the saved iteration and env-step count.

Env constructor arguments go in `env_config` (e.g. `{"model_path": ...}`); RLlib's own
keys (`num_envs`) are taken out before they reach the env.

    python examples/rllib_ppo.py                                 # both envs, 3 iterations
    python examples/rllib_ppo.py --env Puba-Track-v0 --iterations 20 --env-runners 2
    python examples/rllib_ppo.py --iterations 1 --batch 400 --vectorize sync
"""

import argparse
import tempfile
import time

import ray
from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.ppo import PPOConfig
from ray.tune.registry import register_env

ENV_IDS = ("Puba-Reach-v0", "Puba-Track-v0")

parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument("--env", choices=ENV_IDS + ("both",), default="both",
                    help="which env to train on (default both, one after the other)")
parser.add_argument("--iterations", type=int, default=3, help="RLlib training iterations per env")
parser.add_argument("--env-runners", type=int, default=1, help="RLlib env runners (processes)")
parser.add_argument("--envs-per-runner", type=int, default=4,
                    help="vector sub-environments per env runner")
parser.add_argument("--vectorize", choices=("vector_entry_point", "sync"),
                    default="vector_entry_point",
                    help="PUBA's batched vector env, or gymnasium's vector of single envs")
parser.add_argument("--batch", type=int, default=1000, help="train_batch_size_per_learner")
parser.add_argument("--cpus", type=int, default=2, help="CPUs of the local Ray")
parser.add_argument("--model-path", default=None, help="dynamics checkpoint (default: shipped)")
args = parser.parse_args()


def make_creator(env_id: str):
    def creator(env_config):
        import gymnasium as gym

        import puba_env  # noqa: F401  (registers the envs in each env runner's process)
        kwargs = dict(env_config)
        num_envs = kwargs.pop("num_envs", None)
        if num_envs is None:
            return gym.make(env_id, **kwargs)
        return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                            **kwargs)
    return creator


def log(env_id: str, result: dict) -> None:
    r = result["env_runners"]
    print(f"{env_id} iteration {result['training_iteration']}: episode return "
          f"{r.get('episode_return_mean', float('nan')):.2f} (mean of "
          f"{r.get('num_episodes', 0)} episodes, length {r.get('episode_len_mean', 0):.1f}), "
          f"{r.get('num_env_steps_sampled_lifetime', 0):.0f} env steps", flush=True)


ray.init(num_cpus=args.cpus, include_dashboard=False)
try:
    for env_id in ENV_IDS if args.env == "both" else (args.env,):
        name = f"puba-{env_id.lower()}"
        register_env(name, make_creator(env_id))
        env_config = {"model_path": args.model_path} if args.model_path else {}
        config = (PPOConfig()
                  .environment(name, env_config=env_config)
                  .env_runners(num_env_runners=args.env_runners,
                               num_envs_per_env_runner=args.envs_per_runner,
                               gym_env_vectorize_mode=args.vectorize)
                  .training(train_batch_size_per_learner=args.batch,
                            minibatch_size=max(50, args.batch // 4), num_epochs=2, lr=3e-4,
                            gamma=0.98))
        t0 = time.time()
        algo = config.build_algo()
        for _ in range(args.iterations):
            log(env_id, algo.train())
        with tempfile.TemporaryDirectory() as ckpt:
            algo.save(ckpt)
            steps = algo.iteration
            algo.stop()
            restored = Algorithm.from_checkpoint(ckpt)
            assert restored.iteration == steps, (restored.iteration, steps)
            log(env_id, restored.train())  # goes on from the saved iteration
            restored.stop()
        print(f"{env_id}: {args.iterations} iterations, checkpoint, restore and one more in "
              f"{time.time() - t0:.0f} s", flush=True)
finally:
    ray.shutdown()
