#!/usr/bin/env python
"""Per-step latency of the paper's learned models, as a control loop sees them.

Batch 1, one torch thread, one frame per call, each numpy path beside the torch path it
replaces, in one process:

* ``EncoderPredictor.step`` for r = 10 (visual) and r = 20 (kinaesthetic), the paper's
  architecture (4 blocks, 4 heads of 256, ff 4, head 128): the numpy plan it runs
  (``models.inference``), and the same ring buffer with one torch forward (the step before);
* the same network's forward pass alone, four ways: the numpy plan, torch's inference plan
  (``EncoderNet._forward_plan``), the module-by-module path, and the module path with
  attention in its standard (unfolded, 4·256-wide) form — what the folding and the plans buy;
* ``KinRegressor.predict_one`` (16 joints → ψ_kin) and ``MappingNet.predict_one``
  (11 glove channels → 16 joints): numpy, and the torch forward at batch 1;
* the whole paper pipeline per frame (Algorithm 1): KinRegressor on one q_arh, the two encoder
  steps and the stacking ensemble, numpy and torch;
* ``predict_series`` throughput (frames/s, batched, torch);
* ``MultiHorizonEncoderPredictor.step`` (M = 24, r = 10), alone and with a horizon per frame.

The paper quotes 10.1–35.5 ms per prediction; the targets here are ≤ 20 µs per encoder step
and ≤ 50 µs p50 for the whole pipeline per frame. Latency
does not depend on the weights' values, so the models are fitted for a few epochs on synthetic
signals only so that they can be called.

Run: ``.venv/bin/python benchmarks/bench_models.py [--steps 5000]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from estimators import Series
from evaluation.timing import cpu_name
from models import (
    EncoderPredictor,
    MappingNet,
    MultiHorizonEncoderPredictor,
    Preset,
    TrainConfig,
    fit_paper_pipeline,
)


class TorchStep:
    """An encoder's step as it was before the numpy plan: the predictor's ring buffer and
    missing-value handling, then one torch forward under ``inference_mode`` (the reference
    the numpy step is compared with)."""

    def __init__(self, enc: EncoderPredictor) -> None:
        self.enc, self.r = enc, enc.window
        self.buf = np.zeros(2 * self.r, dtype=np.float32)
        self.pos, self.seen, self.last = 0, False, float("nan")

    def __call__(self, z: float) -> float:
        sc = self.enc.x_scaler_
        mn, scale = float(sc.min_), float(sc.scale_)
        if z == z:
            v = (float(z) - mn) / scale
            if not self.seen:
                self.buf[:] = v
                self.seen = True
            self.last = v
        elif not self.seen:
            return float("nan")
        else:
            v = self.last
        r, i = self.r, self.pos
        self.buf[i] = self.buf[i + r] = v
        self.pos = i = (i + 1) % r
        x = torch.from_numpy(self.buf[i : i + r]).view(1, r, 1)
        with torch.inference_mode():
            y = float(self.enc.net_(x))
        return y * scale + mn


def timed(fn, args_list, warmup: int) -> tuple[float, float]:
    """p50 and p99 of one call (µs) over ``args_list`` after ``warmup`` calls."""
    for a in args_list[:warmup]:
        fn(*a)
    ts = np.empty(len(args_list))
    clock = time.perf_counter
    for i, a in enumerate(args_list):
        t0 = clock()
        fn(*a)
        ts[i] = clock() - t0
    ts *= 1e6
    return float(np.percentile(ts, 50)), float(np.percentile(ts, 99))


def psi_stream(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 30
    return 0.6 * np.sin(0.7 * t) + 0.2 * np.sin(2.3 * t + 1) + 0.01 * rng.standard_normal(n)


def fake_sessions(n_sessions: int, n: int, seed: int) -> list[SimpleNamespace]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_sessions):
        t = np.arange(n) / 30
        q = 0.4 + 0.3 * np.sin(t[:, None] * rng.uniform(0.5, 2, 16) + rng.uniform(0, 6, 16))
        psi = q[:, 0] - q[:, 5]
        out.append(SimpleNamespace(t=t, psi=psi, psi_vis=psi + 0.01 * rng.standard_normal(n),
                                   q_arh=q, name=f"bench{i}"))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=5000, help="timed calls per row")
    ap.add_argument("--warmup", type=int, default=300, help="untimed calls first")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    n = args.steps + args.warmup
    fit_cfg = TrainConfig(epochs=2, batch_size=128, lr=1e-3, threads=1, progress=False)
    rows: list[tuple[str, str, str, str]] = []

    z = psi_stream(n, 0)
    ser = Series(np.arange(n) / 30, z, ("vis",), z)
    for r in (10, 20):
        enc = EncoderPredictor(r, 1, train_config=fit_cfg).fit([Series(ser.t[:2000], z[:2000], ("vis",), z[:2000])])
        enc.reset()
        p50, p99 = timed(enc.step, [(v,) for v in z], args.warmup)
        rows.append((f"EncoderPredictor.step r={r}", f"{p50:.1f}", f"{p99:.1f}", "ring buffer + numpy plan"))
        p50, p99 = timed(TorchStep(enc), [(v,) for v in z], args.warmup)
        rows.append((f"  step via torch r={r}", f"{p50:.0f}", f"{p99:.0f}", "ring buffer + torch forward (before)"))
        net = enc.net_
        xn = enc.x_scaler_.transform(z[:r]).astype(np.float32)  # (r,)
        plan = net.numpy_plan()
        p50, p99 = timed(plan, [(xn,)] * min(n, 2000 + args.warmup), args.warmup)
        rows.append((f"  forward, numpy plan r={r}", f"{p50:.1f}", f"{p99:.1f}", "blocks = one exact constant"))
        x = torch.from_numpy(xn).view(1, r, 1)
        calls = [(x,)] * min(n, 2000 + args.warmup)
        with torch.inference_mode():
            p50, p99 = timed(net, calls, args.warmup)
            rows.append((f"  forward, torch plan r={r}", f"{p50:.0f}", f"{p99:.0f}", "torch, gathered tensors"))
            p50, p99 = timed(net.forward_modules, calls, args.warmup)
            rows.append((f"  forward, module by module r={r}", f"{p50:.0f}", f"{p99:.0f}", "training path"))
        t0 = time.perf_counter()
        enc.predict_series(ser)
        fps = len(ser) / (time.perf_counter() - t0)
        rows.append((f"  predict_series r={r}", "-", "-", f"{fps:,.0f} frames/s (batched)"))
        for b in net.blocks:
            b.attn.folded = False  # standard attention: q, k, v of width 4·256, module path
        with torch.inference_mode():
            p50, p99 = timed(net.forward_modules, calls, args.warmup)
        rows.append((f"  forward, unfolded attention r={r}", f"{p50:.0f}", f"{p99:.0f}", "q/k/v 1→1024"))
        t0 = time.perf_counter()
        enc.predict_series(ser)
        fps = len(ser) / (time.perf_counter() - t0)
        rows.append((f"  predict_series, unfolded r={r}", "-", "-", f"{fps:,.0f} frames/s (batched)"))

        for b in net.blocks:
            b.attn.folded = True

    # the multi-horizon encoder (M = 24 outputs), r = 10: step alone, and with a horizon per frame
    mh = MultiHorizonEncoderPredictor(10, 24, 3, train_config=fit_cfg, fps=30.0)
    mh.fit([Series(ser.t[:2000], z[:2000], ("vis",), z[:2000])])
    taus = 0.02 + 0.8 * np.random.default_rng(1).random(n)  # 20-820 ms: between outputs, some clamped
    mh.reset()
    p50, p99 = timed(mh.step, [(v,) for v in z], args.warmup)
    rows.append(("MultiHorizonEncoderPredictor.step M=24", f"{p50:.1f}", f"{p99:.1f}", "numpy plan, r = 10"))
    mh.reset()
    p50, p99 = timed(mh.step, list(zip(z, taus)), args.warmup)
    rows.append(("  step(z, horizon) M=24", f"{p50:.1f}", f"{p99:.1f}", "a new horizon every frame"))

    sessions = fake_sessions(3, 400, 1)
    pipe = fit_paper_pipeline(sessions[:2], sessions[2:], Preset.QUICK, progress=False)
    test = fake_sessions(1, n, 2)[0]
    p50, p99 = timed(pipe.kin.predict_one, [(q,) for q in test.q_arh], args.warmup)
    rows.append(("KinRegressor.predict_one", f"{p50:.1f}", f"{p99:.1f}", "16 → 64 → 64 → 1, numpy"))
    kin_net, sx, sy = pipe.kin.net_, pipe.kin.x_scaler_, pipe.kin.y_scaler_

    def kin_torch(q: np.ndarray) -> float:
        x = torch.from_numpy(((q - sx.min_) / sx.scale_).astype(np.float32)).view(1, 16)
        with torch.inference_mode():
            y = float(kin_net(x))
        return float((y * sy.scale_ + sy.min_)[0])

    p50, p99 = timed(kin_torch, [(q,) for q in test.q_arh], args.warmup)
    rows.append(("  KinRegressor via torch", f"{p50:.0f}", f"{p99:.0f}", "batch-1 torch forward (before)"))
    glove = np.random.default_rng(3).uniform(0, 1, (400, 11))
    mp = MappingNet(train_config=fit_cfg).fit(glove, np.random.default_rng(4).uniform(-1, 1, (400, 16)))
    p50, p99 = timed(mp.predict_one, [(g,) for g in glove] * (n // 400 + 1), args.warmup)
    rows.append(("MappingNet.predict_one", f"{p50:.1f}", f"{p99:.1f}", "11 → 6 → 6 → 16 (tanh), numpy"))
    p50, p99 = timed(mp.predict, [(g,) for g in glove] * (n // 400 + 1), args.warmup)
    rows.append(("  MappingNet.predict, one row", f"{p50:.0f}", f"{p99:.0f}", "torch, with its checks"))
    pipe.reset()
    p50, p99 = timed(pipe.step, list(zip(test.psi_vis, test.q_arh)), args.warmup)
    rows.append(("Paper pipeline per frame", f"{p50:.1f}", f"{p99:.1f}", "kin + 2 encoders + stacking, numpy"))
    ens = pipe.ensemble
    steps = [TorchStep(p) for p, _ in ens.bases]
    coef, icpt = [float(c) for c in ens.coef_], float(ens.intercept_)

    def pipeline_torch(psi_vis: float, q: np.ndarray) -> float:
        zk = kin_torch(q)
        return icpt + coef[0] * steps[0](psi_vis) + coef[1] * steps[1](zk)

    p50, p99 = timed(pipeline_torch, list(zip(test.psi_vis, test.q_arh)), args.warmup)
    rows.append(("  paper pipeline via torch", f"{p50:.0f}", f"{p99:.0f}", "the same, torch forwards (before)"))

    print(f"CPU: {cpu_name()} ({os.cpu_count()} logical cores); torch {torch.__version__},"
          f" {torch.get_num_threads()} thread; batch 1; {args.steps} timed calls per row")
    w = max(len(r[0]) for r in rows)
    print(f"{'model':<{w}}  {'p50 µs':>8}  {'p99 µs':>8}  note")
    for name, a, b, note in rows:
        print(f"{name:<{w}}  {a:>8}  {b:>8}  {note}")
    print("paper: 10.1–35.5 ms per prediction; targets here: encoder step <= 20 µs, pipeline <= 50 µs p50")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
