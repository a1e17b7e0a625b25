"""num_threads: the BLAS threads of the batched model step, set around the step only."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from threadpoolctl import ThreadpoolController

import puba_env  # noqa: F401
from puba_env.dynamics.inference import available_cores, default_num_threads


def _blas_threads() -> list[int]:
    """Thread counts of numpy's own BLAS (other libraries may bring their own)."""
    numpy_dir = str(Path(np.__file__).parent)
    return [lib["num_threads"] for lib in ThreadpoolController().info()
            if lib["user_api"] == "blas"
            and lib["filepath"].startswith((numpy_dir + "/", numpy_dir + ".libs"))]


def test_default_is_half_the_cores():
    assert default_num_threads() == max(1, available_cores() // 2)
    env = gym.make("Puba-Reach-v0")
    assert env.unwrapped.core.num_threads == default_num_threads()


@pytest.mark.parametrize("n", [1, 2])
def test_blas_threads_during_the_step_and_restored_after(n, tiny_model, monkeypatch):
    venv = gym.make_vec("Puba-Reach-v0", num_envs=16, vectorization_mode="vector_entry_point",
                        model_path=str(tiny_model), num_threads=n)
    model = venv.unwrapped.core.backend.model
    assert model.route(16) == "numpy"  # 16 envs: BLAS products
    seen = []
    inner = model._advance_blas

    def spy(*args):
        seen.append(_blas_threads())
        return inner(*args)

    monkeypatch.setattr(model, "_advance_blas", spy)
    before = _blas_threads()
    venv.reset(seed=0)
    venv.step(np.zeros((16, 14), np.float32))
    assert seen and all(t == [n] * len(t) for t in seen)
    assert _blas_threads() == before


def test_overlapping_steps_restore_the_count_the_first_found():
    """Envs stepped from two threads (the studio's sessions): one's step may begin before
    the other's ends, and the process's BLAS thread count must come back as it was, not as
    the second step found it."""
    from threadpoolctl import threadpool_limits
    from puba_env.dynamics.inference import BlasThreads
    with threadpool_limits(limits=3, user_api="blas"):
        before = _blas_threads()
        a, b = BlasThreads(1), BlasThreads(1)
        a.__enter__()
        b.__enter__()  # finds 1 thread, set by a
        assert _blas_threads() == [1] * len(before)
        a.__exit__(None, None, None)
        b.__exit__(None, None, None)
        assert _blas_threads() == before == [3] * len(before)


def test_mujoco_threads_follow_num_threads():
    venv = gym.make_vec("Puba-Reach-v0", num_envs=4, vectorization_mode="vector_entry_point",
                        dynamics="mujoco", num_threads=2)
    assert venv.unwrapped.core.backend.sim.nthread == 2
    env = gym.make("Puba-Reach-v0", dynamics="mujoco", num_threads=2)
    assert env.unwrapped.core.backend.sim.nthread == 1  # one env: one thread is enough


def test_one_model_stepped_from_several_threads_at_once():
    """The batched step keeps scratch arrays per thread: threads stepping one model at the
    same time (different batches) each get exactly what stepping alone gives."""
    import threading
    from puba_env.dynamics.inference import DynamicsModel
    m = DynamicsModel.load()
    rng = np.random.default_rng(0)
    batches = []
    for i in range(6):
        B = 16 + 8 * i  # BLAS route, and a batch size of its own per thread
        x0 = rng.normal(128, 20, (B, 13, 2))
        h = m.initial_hidden(x0, np.zeros_like(x0), np.zeros((B, 14)), np.zeros((B, 14)))
        batches.append((h, rng.uniform(-30, 30, (B, 14))))
    alone = [m.step(h, tq) for h, tq in batches]
    got: dict[int, list] = {}

    def work(i: int) -> None:
        h, tq = batches[i]
        got[i] = [m.step(h, tq) for _ in range(30)]

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(batches))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i, (h_ref, dx_ref) in enumerate(alone):
        for h_new, dx in got[i]:
            np.testing.assert_array_equal(h_new, h_ref)
            np.testing.assert_array_equal(dx, dx_ref)
    assert len(m._scratch) <= 4
