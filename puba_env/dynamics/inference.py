"""Fast batched inference of a trained dynamics model without torch, for the envs.

The envs step the model one 20 ms step at a time, often for a single env, where torch's
per-call overhead would dominate. Here the weights are extracted once into numpy arrays and the
GRU cell is written out (same gate equations and layout as `torch.nn.GRU`):

    r = sigmoid(W_ir e + b_ir + W_hr h + b_hr)
    z = sigmoid(W_iz e + b_iz + W_hz h + b_hz)
    n = tanh(W_in e + b_in + r * (W_hn h + b_hn))
    h' = (1 - z) * n + z * h

The torque normalisation (a - mean) / std is folded into FC_a, and dx_scale into FC_dx's
output, so a step is a handful of matrix products. Below `blas_min_batch` envs (default 6) a
one-layer GRU steps through a numba-compiled kernel (`kernels.gru_step`, one call per step
instead of some twenty numpy calls); from there on the matrix products go to numpy's BLAS and
the element-wise gate arithmetic to one compiled pass (`kernels.gru_gates`). Both give the
same numbers to float rounding, and so does torch's fused GRU (backend "torch", kept as the
reference). Usage:

    model = DynamicsModel.load()                  # shipped default weights
    h = model.initial_hidden(x0, dx0)             # (B, 13, 2) px each -> (B, H)
    h = model.initial_hidden(x0, dx0, q0, qd0)    # a pose_input model also reads the 3D start
    h, dx = model.step(h, torque)                 # (B, 14) N·m -> (B, H), (B, 13, 2) px

With more than one GRU layer the hidden state is (B, layers, H). The single-step MLP ablation
is served through the same interface: its "hidden state" is the current state (x, dx) in
pixels, flattened to (B, 4K).
"""

from __future__ import annotations

import copy
import os
import threading
from importlib import resources
from pathlib import Path

import numpy as np

from puba_env.dynamics.kernels import gru_gates, gru_step, saturate, tanh_scale
from puba_env.dynamics.weights import InferenceWeights, from_checkpoint, load_weights

DEFAULT_WEIGHTS = "dynamics_default.pt"
BACKENDS: tuple[str, ...] = ("auto", "numba", "numpy", "torch")
#: Start poses whose holding torques a model remembers (the start pool has 4096 a part).
HOLD_CACHE_POSES = 16384


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def default_num_threads() -> int:
    """Half the available cores (at least one): an env usually shares the machine with the
    learner that drives it, and BLAS threads that wait for a busy core slow every step
    (benchmarks/bench_envs.py --busy-core measures it)."""
    return max(1, available_cores() // 2)


class BlasThreads:
    """Sets numpy's BLAS thread count around the env's matrix products and restores it.

    Uses threadpoolctl's controllers of numpy's BLAS (the libraries shipped inside numpy,
    or every BLAS loaded if numpy uses a system one), found once; a switch costs about a
    microsecond, against a millisecond per batched step. The thread count is the process's,
    so the count is saved when the first of any overlapping contexts (envs stepped from
    several threads, as the studio's sessions are) begins and restored when the last ends.
    """

    _libs: list | None = None
    _lock = threading.Lock()
    _depth = 0
    _saved: list[int] = []

    def __init__(self, n: int) -> None:
        if BlasThreads._libs is None:
            from threadpoolctl import ThreadpoolController
            libs = list(ThreadpoolController().select(user_api="blas").lib_controllers)
            numpy_dir = str(Path(np.__file__).parent)
            # Wheels keep them in numpy/.dylibs (macOS) or numpy.libs beside numpy.
            own = [lib for lib in libs if str(lib.filepath).startswith(
                (numpy_dir + os.sep, numpy_dir + ".libs"))]
            BlasThreads._libs = own or libs
        self.n = int(n)

    def __enter__(self) -> "BlasThreads":
        cls = BlasThreads
        with cls._lock:
            if cls._depth == 0:
                cls._saved = [lib.get_num_threads() for lib in self._libs]
            cls._depth += 1
            for lib in self._libs:
                lib.set_num_threads(self.n)
        return self

    def __exit__(self, *exc) -> None:
        cls = BlasThreads
        with cls._lock:
            cls._depth -= 1
            if cls._depth == 0:
                for lib, n in zip(self._libs, cls._saved):
                    lib.set_num_threads(n)


def default_weights_path() -> Path:
    """Where the shipped default weights live (the file may not exist in a source tree)."""
    return Path(str(resources.files("puba_env") / "data" / DEFAULT_WEIGHTS))


class DynamicsModel:
    """A trained dynamics model as numpy arrays: batched, stateless, float32 or float64."""

    def __init__(self, weights: InferenceWeights, dtype: type | np.dtype = np.float32,
                 backend: str = "auto", blas_min_batch: int = 6,
                 num_threads: int | None = None) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.backend = backend
        #: BLAS threads of the batched matrix products (None: leave numpy's setting); the
        #: compiled kernels are single-threaded.
        self.num_threads = num_threads
        self._blas = None if num_threads is None else BlasThreads(num_threads)
        self.blas_min_batch = int(blas_min_batch)
        self._torch_net = None
        self._scratch: dict[int, tuple[np.ndarray, ...]] = {}
        self._hold_cache: dict[bytes, np.ndarray] = {}  # start pose -> its holding torque
        if not isinstance(weights, InferenceWeights):  # a loaded torch Checkpoint
            weights = from_checkpoint(weights)
        self.weights = weights
        self.path = weights.path
        self.config = config = weights.config
        self.stats: dict = weights.stats
        self.arch: str = config.arch
        self.num_keypoints: int = config.num_keypoints
        self.num_dofs: int = config.num_dofs
        self.num_layers: int = config.num_layers if self.arch == "gru" else 1
        #: Whether `initial_hidden` needs the start's joint angles and velocities.
        self.pose_input: bool = bool(config.pose_input)
        #: Whether such a model also starts without a pose (from keypoints alone).
        self.pose_optional: bool = bool(config.pose_optional)
        #: Whether its torque embedding reads the start's holding torque (then the state is
        #: the GRU's h followed by that term of the embedding, W_r n(tau_hold(q_0))).
        self.hold_input: bool = bool(config.hold_input)
        self.dtype = np.dtype(dtype)
        n = weights.norm()
        f = self.dtype
        K = self.num_keypoints
        self._x_center = n.x_center.reshape(-1).astype(f)
        self._x_scale = n.x_scale.reshape(-1).astype(f)
        self._dx_scale_flat = n.dx_scale.reshape(-1).astype(f)
        self._limit = n.torque_limit.astype(f)
        sd = {k: weights.array(k) for k in weights.arrays}
        if self.arch == "gru":
            self.hidden_size: int = config.hidden_size
            # [x, dx] normalisation folded into FC_h: s0_n = s0 * inv + off.
            inv = np.concatenate([1.0 / n.x_scale.reshape(-1), 1.0 / n.dx_scale.reshape(-1)])
            off = np.concatenate([-n.x_center.reshape(-1) / n.x_scale.reshape(-1),
                                  np.zeros(2 * K)])
            W, b = sd["fc_h.weight"], sd["fc_h.bias"]
            self._Wh = (W[:, :4 * K] * inv).T.astype(f)
            self._bh = (b + W[:, :4 * K] @ off).astype(f)
            if self.pose_input:
                # The pose block's normalisation folded in the same way; its constant part
                # (centring, and the "known" column) is a bias added only where the pose is
                # known.
                D = self.num_dofs
                pn = weights.pose_norm()
                inv_q = np.concatenate([1.0 / pn["q_scale"], 1.0 / pn["qvel_scale"]])
                off_q = np.concatenate([-pn["q_center"] / pn["q_scale"], np.zeros(D)])
                Wq = W[:, 4 * K:4 * K + 2 * D]
                self._Whq = (Wq * inv_q).T.astype(f)
                bq = Wq @ off_q
                if self.pose_optional:
                    bq = bq + W[:, 4 * K + 2 * D]
                self._bhq = bq.astype(f)
            W, b = sd["fc_a.weight"], sd["fc_a.bias"]
            self._Wa = (W / n.torque_std).T.astype(f)
            self._ba = (b - W @ (n.torque_mean / n.torque_std)).astype(f)
            self._ones_a = np.ones_like(self._ba)  # the embedding's tanh is not scaled
            if self.hold_input:
                W = sd["fc_r.weight"]
                self._Wr = np.ascontiguousarray((W / n.torque_std).T.astype(f))
                self._br = (-W @ (n.torque_mean / n.torque_std)).astype(f)
            self._Wih = [sd[f"gru.weight_ih_l{i}"].T.astype(f) for i in range(self.num_layers)]
            self._Whh = [sd[f"gru.weight_hh_l{i}"].T.astype(f) for i in range(self.num_layers)]
            self._bih = [sd[f"gru.bias_ih_l{i}"].astype(f) for i in range(self.num_layers)]
            self._bhh = [sd[f"gru.bias_hh_l{i}"].astype(f) for i in range(self.num_layers)]
            self._Wdx = sd["fc_dx.weight"].T.astype(f)
            self._bdx = sd["fc_dx.bias"].astype(f)
            # Transposes come out column-major; keep every weight row-major (C-contiguous).
            for name in ("_Wh", "_Wa", "_Wdx"):
                setattr(self, name, np.ascontiguousarray(getattr(self, name)))
            self._Wih = [np.ascontiguousarray(w) for w in self._Wih]
            self._Whh = [np.ascontiguousarray(w) for w in self._Whh]
            # The compiled kernel reads torch's (out, in) layout: one dot product per output.
            self._kernel_weights = (
                np.ascontiguousarray(self._Wa.T), self._ba, np.ascontiguousarray(self._Wih[0].T),
                self._bih[0], np.ascontiguousarray(self._Whh[0].T), self._bhh[0],
                np.ascontiguousarray(self._Wdx.T), self._bdx, self._dx_scale_flat)
        elif self.arch == "mlp":
            self.hidden_size = 4 * K
            self._mlp = [(W.T.astype(f), b.astype(f)) for W, b in weights.mlp_layers()]
            self._t_mean = n.torque_mean.astype(f)
            self._t_std = n.torque_std.astype(f)
        else:  # pragma: no cover - ModelConfig allows only the two
            raise TypeError(f"unsupported architecture {self.arch!r}")

    @classmethod
    def load(cls, path: str | Path | None = None, dtype: type | np.dtype = np.float32,
             backend: str = "auto", num_threads: int | None = None) -> "DynamicsModel":
        """Load a checkpoint or its `.npz` mirror (None: the shipped default weights); a
        checkpoint with a current mirror beside it loads from that, without torch
        (`weights.load_weights`).

        backend: "numba" always uses the compiled kernel (one-layer GRUs; others fall back to
        numpy), "numpy" always BLAS products with compiled gates, "torch" torch's fused GRU;
        "auto" (the default) the kernel below `blas_min_batch` envs and BLAS from there on
        (the crossover measured by `benchmarks/bench_dynamics_inference.py`).
        """
        if path is None:
            path = default_weights_path()
            if not path.is_file():
                raise FileNotFoundError(
                    f"no default dynamics weights are shipped at {path}; train a model with "
                    f"`puba-dynamics train` and pass its checkpoint path")
        return cls(load_weights(path), dtype=dtype, backend=backend,
                   num_threads=num_threads)

    @classmethod
    def shared(cls, path: str | Path | None = None,
               num_threads: int | None = None) -> "DynamicsModel":
        """`load(path)` (float32, backend "auto") whose weights are shared, read-only, with
        every other model of the same file this process made so (`puba_env.shared`): the
        envs' way to load, since each env holds one model. Each model keeps its own scratch
        buffers, caches and thread setting, so models stay independent of each other."""
        from puba_env.shared import shared
        model = copy.copy(shared(_load_read_only,
                                 default_weights_path() if path is None else path))
        model.num_threads = num_threads
        model._blas = None if num_threads is None else BlasThreads(num_threads)
        model._scratch, model._hold_cache, model._torch_net = {}, {}, None
        return model

    # ----------------------------------------------------------------------------------------
    def _as(self, a: np.ndarray, shape_tail: tuple[int, ...], name: str) -> np.ndarray:
        a = np.asarray(a, dtype=self.dtype)
        if a.ndim != len(shape_tail) + 1 or a.shape[1:] != shape_tail:
            raise ValueError(f"{name} must have shape (B, {', '.join(map(str, shape_tail))}), "
                             f"got {a.shape}")
        return a

    @property
    def hidden_shape(self) -> tuple[int, ...]:
        """Shape of one env's hidden state."""
        if self.arch == "gru" and self.num_layers > 1:
            return (self.num_layers, self.hidden_size)
        if self.hold_input:
            return (self.hidden_size + self.config.embed_size,)
        return (self.hidden_size,)

    @property
    def reads_pose(self) -> bool:
        """Whether `initial_hidden` reads the start's 3D pose (when it is given)."""
        return self.pose_input or self.hold_input

    @property
    def needs_pose(self) -> bool:
        """Whether `initial_hidden` must be given every start's 3D pose."""
        return (self.pose_input or self.hold_input) and not self.pose_optional

    def initial_hidden(self, x0: np.ndarray, dx0: np.ndarray, qpos0: np.ndarray | None = None,
                       qvel0: np.ndarray | None = None) -> np.ndarray:
        """Hidden state from start keypoints and offsets, both (B, K, 2) in pixels, and for a
        `pose_input` model the start's joint angles (B, D) rad and velocities (B, D) rad/s; a
        `hold_input` model reads the holding torque of qpos0 (a `pose_optional` one none
        without it, or for its NaN rows); other models ignore them."""
        if self._blas is None:
            return self._initial_hidden(x0, dx0, qpos0, qvel0)
        # The model's thread count holds here too: a reset's few rows wait for BLAS threads
        # on a busy core far longer than they compute.
        with self._blas:
            return self._initial_hidden(x0, dx0, qpos0, qvel0)

    def _initial_hidden(self, x0: np.ndarray, dx0: np.ndarray, qpos0: np.ndarray | None,
                        qvel0: np.ndarray | None) -> np.ndarray:
        K = self.num_keypoints
        x0 = self._as(x0, (K, 2), "x0")
        dx0 = self._as(dx0, (K, 2), "dx0")
        if x0.shape != dx0.shape:
            raise ValueError(f"x0 and dx0 differ in shape: {x0.shape} vs {dx0.shape}")
        # Explicit sizes (not -1) so that an empty batch (no env to reset) works too.
        x0, dx0 = x0.reshape(len(x0), 2 * K), dx0.reshape(len(dx0), 2 * K)
        if self.arch == "mlp":
            return np.concatenate([x0, dx0], axis=1)
        pre = np.concatenate([x0, dx0], axis=1) @ self._Wh + self._bh
        if self.pose_input:
            if qpos0 is None or qvel0 is None:
                if not self.pose_optional:
                    raise ValueError("this model starts from the body's 3D pose too: pass "
                                     "qpos0 and qvel0 (B, num_dofs), e.g. from puba_env.ik")
            else:
                D = self.num_dofs
                qpos0, qvel0 = self._as(qpos0, (D,), "qpos0"), self._as(qvel0, (D,), "qvel0")
                if len(qpos0) != len(x0) or len(qvel0) != len(x0):
                    raise ValueError(f"batch sizes differ: x0 has {len(x0)}, qpos0 "
                                     f"{len(qpos0)}, qvel0 {len(qvel0)}")
                known = np.isfinite(qpos0).all(axis=1) & np.isfinite(qvel0).all(axis=1)
                if not self.pose_optional and not known.all():
                    raise ValueError("qpos0 and qvel0 must be finite for this model (it has "
                                     "no 2D-only start; see pose_optional)")
                q = np.nan_to_num(np.concatenate([qpos0, qvel0], axis=1))
                pre += known[:, None] * (q @ self._Whq + self._bhq)
        h = np.tanh(pre)
        if self.num_layers > 1:
            return h.reshape(len(h), self.num_layers, self.hidden_size)
        if self.hold_input:
            return np.concatenate([h, self._hold_term(qpos0, len(h))], axis=1)
        return h

    def _hold_term(self, qpos0: np.ndarray | None, batch: int) -> np.ndarray:
        from puba_env.agent import shared_agent
        from puba_env.inverse_dynamics import holding_torques
        # A pose_optional model reads no holding torque where the pose is not known.
        if qpos0 is None:
            if self.pose_optional:
                return np.zeros((batch, self._Wr.shape[1]), dtype=self.dtype)
            raise ValueError("this model reads the torque that holds the start pose: pass "
                             "qpos0 (B, num_dofs), e.g. from puba_env.ik")
        q = self._as(qpos0, (self.num_dofs,), "qpos0")
        known = np.isfinite(q).all(axis=1)
        if len(q) != batch:
            raise ValueError(f"qpos0 must have {batch} rows, got {q.shape}")
        if not (self.pose_optional or known.all()):
            raise ValueError("qpos0 must be finite for this model (it has no start without a "
                             "pose; see pose_optional)")
        q = np.where(known[:, None], q, 0.0).astype(np.float64)
        # Envs start from a pool of a few thousand poses over and over: each pose's torque
        # is worked out once (MuJoCo's inverse dynamics is most of a vector env's resets).
        keys = [row.tobytes() for row in q]
        cache = self._hold_cache
        rows = [cache.get(k) for k in keys]
        missing = [i for i, r in enumerate(rows) if r is None]
        if missing:
            if len(cache) + len(missing) > HOLD_CACHE_POSES:
                cache.clear()
            tau = holding_torques(shared_agent(), q[missing])
            for i, t in zip(missing, np.clip(tau, -self._limit, self._limit).astype(self.dtype)):
                rows[i] = cache[keys[i]] = t
        tau = np.array(rows, dtype=self.dtype).reshape(len(q), self.num_dofs)
        return (tau @ self._Wr + self._br) * known[:, None]

    def step(self, h: np.ndarray, torque: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One step: hidden (B, ...) and torque (B, D) N·m -> new hidden, dx (B, K, 2) px."""
        torque = self._as(torque, (self.num_dofs,), "torque")
        h = self._as(h, self.hidden_shape, "h")
        if len(h) != len(torque):
            raise ValueError(f"batch sizes differ: h has {len(h)}, torque {len(torque)}")
        h = np.array(h, dtype=self.dtype, order="C")  # the caller's array stays as it was
        dx = np.empty((len(h), 2 * self.num_keypoints), dtype=self.dtype)
        self.advance(h, torque, dx)
        return h, dx.reshape(len(h), self.num_keypoints, 2)

    def route(self, batch: int) -> str:
        """Which implementation steps a batch of this size: numba, numpy, torch or mlp."""
        if self.arch == "mlp":
            return "mlp"
        if self.backend == "torch":
            return "torch"
        if self.num_layers == 1 and (self.backend == "numba" or (
                self.backend == "auto" and batch < self.blas_min_batch)):
            return "numba"
        return "numpy"

    def advance(self, h: np.ndarray, torque: np.ndarray, dx_out: np.ndarray) -> None:
        """`step` in place and unchecked, for callers that own their buffers (the envs).

        h: (B, *hidden_shape) C-contiguous array of the model's dtype, overwritten with the
        new hidden state; torque: (B, D) N·m; dx_out: (B, 2K) array receiving dx in pixels.
        """
        route = self.route(len(h))
        if route == "numba":
            gru_step(h, torque, self._limit, *self._kernel_weights, dx_out)
            return
        if route == "torch":
            h[...], dx = self._step_torch(h, torque)
            dx_out[...] = dx.reshape(dx_out.shape)
            return
        if self._blas is not None:
            with self._blas:
                self._advance_blas(h, torque, dx_out, route)
        else:
            self._advance_blas(h, torque, dx_out, route)

    def _advance_blas(self, h: np.ndarray, torque: np.ndarray, dx_out: np.ndarray,
                      route: str) -> None:
        if route == "mlp":
            a = np.clip(torque, -self._limit, self._limit).astype(self.dtype, copy=False)
            h[...], dx_out[...] = self._step_mlp(h, a)
            return
        B, H = len(h), self.hidden_size
        a, pre, emb, gi, gh, hc, dxp = self._buffers(B)
        saturate(torque, self._limit, a)
        np.matmul(a, self._Wa, out=pre)
        if self.hold_input:
            pre += h[:, H:]
            layers = [h[:, :H]]
        else:
            layers = [h] if self.num_layers == 1 else [h[:, i] for i in range(self.num_layers)]
        tanh_scale(pre, self._ba, self._ones_a, emb)  # out of place: it vectorises
        inp = emb
        for i, hl in enumerate(layers):
            np.matmul(inp, self._Wih[i], out=gi)
            if hl.flags.c_contiguous:
                np.matmul(hl, self._Whh[i], out=gh)
                gru_gates(gi, self._bih[i], gh, self._bhh[i], hl)  # in the caller's buffer
                inp = hl
            else:  # a layer of a multi-layer or hold state: strided, 4x slower in place
                np.copyto(hc, hl)
                np.matmul(hc, self._Whh[i], out=gh)
                gru_gates(gi, self._bih[i], gh, self._bhh[i], hc)
                hl[...] = hc
                inp = hc
        np.matmul(inp, self._Wdx, out=dxp)
        tanh_scale(dxp, self._bdx, self._dx_scale_flat,
                   dx_out.reshape(B, 2 * self.num_keypoints))

    def _buffers(self, batch: int) -> tuple[np.ndarray, ...]:
        """Scratch arrays of the batched step (the saturated torque, FC_a's product and the
        embedding, both gate products, a hidden layer, FC_dx's product), kept per thread for
        its last batch size: an env steps one size again and again, and fresh megabyte
        arrays every step cost page faults."""
        key = threading.get_ident()
        bufs = self._scratch.get(key)
        if bufs is None or len(bufs[0]) != batch:
            if len(self._scratch) >= 4:  # threads come and go (a server's): keep a few
                self._scratch.pop(next(iter(self._scratch)))
            f, H, E = self.dtype, self.hidden_size, self._Wa.shape[1]
            bufs = self._scratch[key] = (
                np.empty((batch, self.num_dofs), f), np.empty((batch, E), f),
                np.empty((batch, E), f), np.empty((batch, 3 * H), f),
                np.empty((batch, 3 * H), f), np.empty((batch, H), f),
                np.empty((batch, 2 * self.num_keypoints), f))
        return bufs

    def _step_torch(self, h: np.ndarray, torque: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import torch

        if self._torch_net is None:
            net = self.weights.torch_model()
            self._torch_net = net.double() if self.dtype == np.float64 else net.float()
        net = self._torch_net
        with torch.no_grad():
            H = self.hidden_size
            hold = torch.from_numpy(np.ascontiguousarray(h[:, H:])) if self.hold_input else None
            ht = torch.from_numpy(np.ascontiguousarray(h[:, :H] if self.hold_input else h))
            ht = ht[None] if self.num_layers == 1 else ht.transpose(0, 1).contiguous()
            a = torch.from_numpy(np.ascontiguousarray(torque, dtype=self.dtype))
            dxn, h_last = net.rollout_normalized(ht, a[:, None], hold)
            dx = (dxn[:, 0] * net.norm.dx_scale).numpy()
            h_new = h_last[0] if self.num_layers == 1 else h_last.transpose(0, 1)
            if self.hold_input:
                h_new = torch.cat([h_new, hold], dim=1)
            return np.ascontiguousarray(h_new.numpy()), dx

    def _step_mlp(self, s: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n2 = 2 * self.num_keypoints
        x, dx = s[:, :n2], s[:, n2:]
        v = np.concatenate([(x - self._x_center) / self._x_scale, dx / self._dx_scale_flat,
                            (a - self._t_mean) / self._t_std], axis=1)
        for i, (W, b) in enumerate(self._mlp):
            v = v @ W + b
            if i < len(self._mlp) - 1:
                v = np.tanh(v)
        dx_new = np.tanh(v) * self._dx_scale_flat
        return np.concatenate([x + dx_new, dx_new], axis=1), dx_new

    def rollout(self, x0: np.ndarray, dx0: np.ndarray, torque: np.ndarray,
                qpos0: np.ndarray | None = None, qvel0: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """States 1..T: torque (B, T, D) -> x, dx of shape (B, T, K, 2) px."""
        torque = np.asarray(torque, dtype=self.dtype)
        h = self.initial_hidden(x0, dx0, qpos0, qvel0)
        x = np.asarray(x0, dtype=self.dtype)
        xs, dxs = [], []
        for t in range(torque.shape[1]):
            h, dx = self.step(h, torque[:, t])
            x = x + dx
            xs.append(x)
            dxs.append(dx)
        return np.stack(xs, axis=1), np.stack(dxs, axis=1)

    def hidden_bytes_per_env(self) -> int:
        """Memory of one env's recurrent state."""
        return int(np.prod(self.hidden_shape)) * self.dtype.itemsize

    def __repr__(self) -> str:
        return (f"DynamicsModel({self.arch}, hidden={self.hidden_size}, layers={self.num_layers}"
                f", keypoints={self.num_keypoints}, dofs={self.num_dofs}, dtype={self.dtype}, "
                f"path={str(self.path)!r})")


def _load_read_only(path: Path) -> DynamicsModel:
    """The model of `path` with every array it holds read-only (`DynamicsModel.shared`)."""
    from puba_env.shared import read_only
    model = DynamicsModel.load(path)
    read_only(vars(model))
    return model


__all__ = ["DynamicsModel", "default_weights_path", "default_num_threads", "available_cores",
           "DEFAULT_WEIGHTS", "BACKENDS"]
