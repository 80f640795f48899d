"""The autoregressive energy predictor of ref [1]: an MLP 11 -> 64 -> 64 -> 32 -> 1 (7,041 parameters).

Inputs per 30 Hz sample t: ``v, w, dv, dw, |v|, |w|, P_{t-1} .. P_{t-5}`` with ``dv = v_t - v_{t-1}``
(per sample, not divided by dt) and powers in mW; output: ``P_t`` in mW. The input and output
normalisation are buffers of the module, saved with the weights.

``NumpyPredictor`` is the same network with the normalisation folded into the first and last
layers. The simulator runs it once per iteration for all E x N robots, and the exported testbed
script carries it too.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_KERNELS: list = []  # imported at first use: numba's import would cost every command's start 0.2 s


def _kernels():
    """The compiled (forward, rollout, clf_rollout), or Nones without numba."""
    if not _KERNELS:
        try:
            from ._mlp_kernel import clf_rollout, forward, rollout
        except ImportError:  # pragma: no cover - numba not installed
            forward = rollout = clf_rollout = None
        _KERNELS[:] = [forward, rollout, clf_rollout]
    return _KERNELS

#: ``energy_method`` choices: "auto" = "kernel" when numba is importable, else "numpy"; "kernel" =
#: compiled, a fixed summation order per row (batch-invariant, bitwise on every CPU); "blas" =
#: compiled with BLAS matmuls (batched runs then equal separate runs only to float32 rounding, CPU
#: dependent; kept for the side-by-side benchmark); "numpy" = the reference path (BLAS as well).
ENERGY_METHODS = ("auto", "kernel", "blas", "numpy")

__all__ = ["ENERGY_METHODS", "FEATURES", "LAGS", "features_from_telemetry", "EnergyPredictor", "NumpyPredictor", "TrainConfig",
           "train_predictor", "evaluate", "save_predictor", "load_predictor", "load_numpy_predictor",
           "SHIPPED_WEIGHTS", "r2_score"]

LAGS = 5
FEATURES = ("v", "w", "dv", "dw", "abs_v", "abs_w") + tuple(f"p_lag{k}" for k in range(1, LAGS + 1))
SHIPPED_WEIGHTS = Path(__file__).with_name("data") / "gternal_predictor.npz"


def _runs(data: dict) -> list[np.ndarray]:
    """Row indices of each contiguous (robot_id, trial) run, in file order."""
    key = np.array([f"{r}|{t}" for r, t in zip(data["robot_id"], data["trial"])], dtype=object)
    cut = np.flatnonzero(key[1:] != key[:-1]) + 1
    return np.split(np.arange(len(key)), cut)


def features_from_telemetry(data: dict) -> tuple[np.ndarray, np.ndarray]:
    """Teacher-forced features X [S, 11] and targets y [S] (mW); the first LAGS samples of a run are skipped."""
    xs, ys = [], []
    for idx in _runs(data):
        v, w, p = data["v"][idx], data["w"][idx], data["power_mW"][idx]
        t = np.arange(LAGS, len(idx))
        lags = np.stack([p[t - k] for k in range(1, LAGS + 1)], axis=1)
        x = np.column_stack([v[t], w[t], v[t] - v[t - 1], w[t] - w[t - 1], np.abs(v[t]), np.abs(w[t]), lags])
        xs.append(x)
        ys.append(p[t])
    return np.concatenate(xs), np.concatenate(ys)


def _torch():
    import torch

    return torch


def EnergyPredictor():  # noqa: N802 - re-exported class, imported lazily so the simulator needs no torch
    from .torch_model import EnergyPredictor as cls

    return cls()


@dataclass(frozen=True)
class TrainConfig:
    seed: int = 0
    epochs: int = 40
    batch_size: int = 256
    lr: float = 2e-3
    weight_decay: float = 0.0


def train_predictor(x: np.ndarray, y: np.ndarray, cfg: TrainConfig = TrainConfig(), log=None):
    """Fit the predictor by minibatch Adam on normalised MSE; reproducible from ``cfg.seed`` (CPU)."""
    torch = _torch()
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    model = EnergyPredictor()
    model.in_mean.copy_(torch.as_tensor(x.mean(axis=0)))
    model.in_std.copy_(torch.as_tensor(np.maximum(x.std(axis=0), 1e-6)))
    model.out_mean.fill_(float(y.mean()))
    model.out_std.fill_(float(max(y.std(), 1e-6)))
    xt = (torch.as_tensor(x) - model.in_mean) / model.in_std
    yt = (torch.as_tensor(y) - model.out_mean) / model.out_std
    xt, yt = xt.float(), yt.float()
    opt = torch.optim.Adam(model.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs)
    n = len(xt)
    for epoch in range(cfg.epochs):
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for i in range(0, n, cfg.batch_size):
            b = perm[i:i + cfg.batch_size]
            loss = torch.mean((model.net(xt[b])[:, 0] - yt[b]) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(b)
        sched.step()
        if log is not None:
            log(f"epoch {epoch + 1}/{cfg.epochs}  normalised mse {total / n:.4f}")
    return model.eval()


def r2_score(y: np.ndarray, yhat: np.ndarray) -> float:
    return float(1.0 - np.sum((y - yhat) ** 2) / np.sum((y - y.mean()) ** 2))


def evaluate(predictor, data: dict) -> dict:
    """R^2 and MAE (mW), teacher-forced (measured lags) and fully autoregressive (own predictions as lags).

    ``predictor`` is a :class:`NumpyPredictor`. The autoregressive rollout of each run starts from
    the first LAGS measured samples.
    """
    x, y = features_from_telemetry(data)
    yhat_tf = predictor(x)
    y_ar, yhat_ar = [], []
    runs = _runs(data)
    # batch all runs of equal length together
    by_len: dict[int, list[np.ndarray]] = {}
    for idx in runs:
        by_len.setdefault(len(idx), []).append(idx)
    for length, group in by_len.items():
        idx = np.stack(group)  # [R, T]
        v, w, p = data["v"][idx], data["w"][idx], data["power_mW"][idx]
        lags = p[:, LAGS - 1::-1][:, :LAGS].copy()  # [R, 5]: P_{t-1}..P_{t-5} at t = LAGS
        preds = np.empty((len(group), length - LAGS))
        for k, t in enumerate(range(LAGS, length)):
            feat = np.column_stack([v[:, t], w[:, t], v[:, t] - v[:, t - 1], w[:, t] - w[:, t - 1],
                                    np.abs(v[:, t]), np.abs(w[:, t]), lags])
            pt = predictor(feat)
            preds[:, k] = pt
            lags = np.column_stack([pt, lags[:, :-1]])
        y_ar.append(p[:, LAGS:].ravel())
        yhat_ar.append(preds.ravel())
    y_ar, yhat_ar = np.concatenate(y_ar), np.concatenate(yhat_ar)
    return {"samples": int(len(y)),
            "teacher_forced": {"r2": r2_score(y, yhat_tf), "mae_mW": float(np.mean(np.abs(y - yhat_tf)))},
            "autoregressive": {"r2": r2_score(y_ar, yhat_ar), "mae_mW": float(np.mean(np.abs(y_ar - yhat_ar)))}}


def set_command(feat: np.ndarray, v: np.ndarray, w: np.ndarray) -> None:
    """Write the command features (v, w, dv, dw, |v|, |w|) of ``feat`` [M, 11] in place; dv, dw
    are against the command already there."""
    feat[:, 2] = v - feat[:, 0]
    feat[:, 3] = w - feat[:, 1]
    feat[:, 0] = v
    feat[:, 1] = w
    feat[:, 4] = np.abs(v)
    feat[:, 5] = np.abs(w)


class NumpyPredictor:
    """The predictor in numpy, normalisation folded into the first and last layers (float64).

    Outputs are clamped to [p_min, p_max] mW: power is never negative, and the clamp bounds any
    one sample's predicted energy, which the safety mask relies on.
    """

    def __init__(self, weights: list[np.ndarray], biases: list[np.ndarray], in_mean, in_std, out_mean, out_std,
                 p_min: float = 0.0, p_max: float = 8000.0):
        w0 = weights[0] / in_std[None, :]
        b0 = biases[0] - w0 @ in_mean
        self.w = [w0.T.copy()] + [wk.T.copy() for wk in weights[1:]]  # [in, out] for x @ W
        self.b = [b0] + list(biases[1:])
        self.w[-1] = self.w[-1] * out_std
        self.b[-1] = self.b[-1] * out_std + out_mean
        self.p_min, self.p_max = float(p_min), float(p_max)
        self.raw = dict(weights=weights, biases=biases, in_mean=in_mean, in_std=in_std, out_mean=out_mean, out_std=out_std)
        self.w32 = [wk.astype(np.float32) for wk in self.w]
        self.b32 = [bk.astype(np.float32) for bk in self.b]
        self._bufs: dict[int, list[np.ndarray]] = {}
        self._kernel_args = None
        self._idle: dict[int, float] = {}

    def _kernel(self) -> tuple:
        if self._kernel_args is None:
            self._kernel_args = (*[np.ascontiguousarray(a) for pair in zip(self.w32[:-1], self.b32[:-1]) for a in pair],
                                 np.ascontiguousarray(self.w32[-1][:, 0]), np.float32(self.b32[-1][0]),
                                 np.float32(self.p_min), np.float32(self.p_max))
        return self._kernel_args

    def fast(self, x: np.ndarray, method: str = "auto") -> np.ndarray:
        """float32 forward for the simulator's hot loop (``x`` float32 [M, 11]), into cached buffers.

        "auto"/"kernel": the compiled forward, a function of each row alone (batch-invariant);
        "numpy"/"blas": numpy matmuls, bias adds and ReLUs in place (the reference). The returned
        array is reused by the next call of the same batch size: copy it to keep it.
        """
        m = x.shape[0]
        bufs = self._bufs.get(m)
        if bufs is None:
            bufs = self._bufs[m] = [np.empty((m, wk.shape[1]), np.float32) for wk in self.w32]
        if method in ("auto", "kernel") and _kernels()[0] is not None:
            out = bufs[-1][:, 0]
            _kernels()[0](np.ascontiguousarray(x, dtype=np.float32), *self._kernel(), out)
            return out
        h = x
        for wk, bk, buf in zip(self.w32[:-1], self.b32[:-1], bufs):
            np.matmul(h, wk, out=buf)
            np.add(buf, bk, out=buf)
            np.maximum(buf, 0.0, out=buf)
            h = buf
        out = bufs[-1]
        np.matmul(h, self.w32[-1], out=out)
        out = out[:, 0]
        out += self.b32[-1][0]
        np.maximum(out, self.p_min, out=out)
        return np.minimum(out, self.p_max, out=out)

    def rollout(self, feat: np.ndarray, v: np.ndarray, w: np.ndarray, k: np.ndarray, level: np.ndarray,
                use: np.ndarray, off: np.ndarray, method: str = "auto") -> None:
        """Run the predictor autoregressively through S iterations of applied commands, in place.

        ``feat`` [M, 11] float32 is the lag state (advanced), ``v, w`` [S, M] the commands,
        ``k`` [M] the drain per mW and ``off`` [M] the power (mW) that does not drain the battery;
        ``u = k * max(P - off, 0)`` is taken from ``level`` and added to ``use`` each iteration.
        ``method``: one of ``ENERGY_METHODS`` ("numpy" is the reference: ``fast`` per iteration).
        """
        if method == "auto":
            method = "kernel" if _kernels()[1] is not None else "numpy"
        if method in ("kernel", "blas"):
            _kernels()[1](feat, v, w, *self._kernel(), off, k, level, use, method == "blas")
            return
        if method != "numpy":
            raise ValueError(f"method: must be one of {', '.join(ENERGY_METHODS)}, got {method!r}")
        for s in range(v.shape[0]):
            set_command(feat, v[s], w[s])
            p = self.fast(feat, "numpy")
            feat[:, 7:] = feat[:, 6:-1].copy()
            feat[:, 6] = p
            u = k * np.maximum(p - off, 0.0)
            level -= u
            use += u

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = x
        for wk, bk in zip(self.w[:-1], self.b[:-1]):
            h = h @ wk
            h += bk
            np.maximum(h, 0.0, out=h)
        out = (h @ self.w[-1])[..., 0] + self.b[-1][0]
        return np.clip(out, self.p_min, self.p_max)

    @classmethod
    def from_torch(cls, model) -> "NumpyPredictor":
        lin = [m for m in model.net if hasattr(m, "weight")]
        return cls([m.weight.detach().double().numpy() for m in lin], [m.bias.detach().double().numpy() for m in lin],
                   model.in_mean.numpy(), model.in_std.numpy(), float(model.out_mean), float(model.out_std))

    def idle_power(self, iters: int = 600) -> float:
        """Fixed point of the idle recursion (v = w = 0): the predictor's standing power, mW (memoised)."""
        if iters in self._idle:
            return self._idle[iters]
        lags = np.full((1, LAGS), 2000.0)
        p = 0.0
        for _ in range(iters):
            p = float(self(np.concatenate([np.zeros((1, 6)), lags], axis=1))[0])
            lags = np.concatenate([[[p]], lags[:, :-1]], axis=1)
        self._idle[iters] = p
        return p


def save_predictor(model, path: str | Path, meta: dict) -> Path:
    from fleetbench.common import atomic_write

    lin = [m for m in model.net if hasattr(m, "weight")]
    arrays = {f"w{i}": m.weight.detach().double().numpy() for i, m in enumerate(lin)}
    arrays.update({f"b{i}": m.bias.detach().double().numpy() for i, m in enumerate(lin)})
    arrays.update(in_mean=model.in_mean.numpy(), in_std=model.in_std.numpy(),
                  out_mean=np.array(float(model.out_mean)), out_std=np.array(float(model.out_std)),
                  meta=np.array(json.dumps(meta)))

    def w(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)

    return atomic_write(path, w)


def read_npz(path: str | Path) -> dict:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        need = [f"w{i}" for i in range(4)] + [f"b{i}" for i in range(4)] + ["in_mean", "in_std", "out_mean", "out_std"]
        missing = [k for k in need if k not in d]
        if missing:
            raise ValueError(f"missing arrays {missing}")
        shapes = [d[f"w{i}"].shape for i in range(4)]
        if shapes != [(64, 11), (64, 64), (32, 64), (1, 32)]:
            raise ValueError(f"layer shapes {shapes} are not 11-64-64-32-1")
    except FileNotFoundError:
        from fleetbench.common import ConfigError

        raise ConfigError(f"predictor: no weights file {str(path)!r}") from None
    except Exception as exc:  # noqa: BLE001 - corrupted or foreign file
        from fleetbench.common import ConfigError

        raise ConfigError(f"predictor: {str(path)!r} is not a valid predictor weights file ({exc})") from None
    return d


def load_numpy_predictor(path: str | Path = SHIPPED_WEIGHTS) -> NumpyPredictor:
    d = read_npz(path)
    return NumpyPredictor([d[f"w{i}"] for i in range(4)], [d[f"b{i}"] for i in range(4)], d["in_mean"], d["in_std"],
                          float(d["out_mean"]), float(d["out_std"]))


def load_predictor(path: str | Path = SHIPPED_WEIGHTS):
    """The shipped predictor as a ``torch.nn.Module`` (normalisation included)."""
    torch = _torch()
    d = read_npz(path)
    model = EnergyPredictor()
    lin = [m for m in model.net if hasattr(m, "weight")]
    with torch.no_grad():
        for i, m in enumerate(lin):
            m.weight.copy_(torch.as_tensor(d[f"w{i}"]))
            m.bias.copy_(torch.as_tensor(d[f"b{i}"]))
        model.in_mean.copy_(torch.as_tensor(d["in_mean"]))
        model.in_std.copy_(torch.as_tensor(d["in_std"]))
        model.out_mean.fill_(float(d["out_mean"]))
        model.out_std.fill_(float(d["out_std"]))
    return model.eval()


def latency_us(predictor, batch: int, repeats: int = 2000) -> float:
    """Median wall time of one forward pass at ``batch`` rows (microseconds)."""
    x = np.random.default_rng(0).normal(size=(batch, 11))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        predictor(x)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)
