"""Frame rate of the ArUco pipeline (``estimators.vision``) at 640×480 on one core.

Frames come from the synthetic world's camera (default 640×480, two 72 px markers, sensor noise,
motion blur of a turning object, an occasional occlusion). Three measurements:

* ``angle(frame)``: one frame, the whole image searched (what a stateless caller pays);
* ``angles(frames)``: a sequence, searched near the markers of the previous frame (what
  ``extract-video`` and the synthetic world pay, decoding aside);
* ``video(path)``: an MJPG file read with ``cv2.VideoCapture`` and measured, decoding included.

Run: ``python benchmarks/bench_vision.py [--frames N]``. OpenCV is held to one thread.
CPU time (``time.process_time``) and wall time are both printed: on a shared machine the CPU
time is the fairer number.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from estimators.vision import ArucoAngleEstimator
from evaluation.synthetic.camera import Camera, draw_effects
from evaluation.synthetic.config import WorldConfig
from evaluation.timing import cpu_name


def frames(n: int, seed: int = 0) -> tuple[list[np.ndarray], np.ndarray]:
    cfg = WorldConfig()
    cam_cfg = cfg.camera
    rng = np.random.default_rng(seed)
    cam = Camera(cam_cfg, cfg.objects[0], rng)
    t = np.arange(n) / cfg.fps
    psi = 0.8 * np.sin(2 * np.pi * 0.3 * t)  # up to 1.5 rad/s: some blur
    uv = np.tile(cam.object_uv, (n, 1))
    fx = draw_effects(cam_cfg, n, cfg.fps, rng, cam.hand_uv, uv)
    out = []
    for k in range(n):
        sub = 0.8 * np.sin(2 * np.pi * 0.3 * (t[k] + np.linspace(-0.015, 0.015, 5)))
        out.append(cam.render(sub, uv[k], fx, k))
    return out, psi


def timed(fn) -> tuple[float, float]:
    c0, w0 = time.process_time(), time.perf_counter()
    fn()
    return time.process_time() - c0, time.perf_counter() - w0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=600)
    args = p.parse_args()
    cv2.setNumThreads(1)
    imgs, psi = frames(args.frames)
    est = ArucoAngleEstimator("DICT_4X4_50", object_id=1, reference_id=0)
    n = len(imgs)
    print(f"machine: {cpu_name()}, Python {platform.python_version()},"
          f" OpenCV {cv2.__version__}, 1 thread; {n} frames {imgs[0].shape[1]}x{imgs[0].shape[0]}")

    got: list[float] = []
    cpu, wall = timed(lambda: got.extend(est.angle(f) for f in imgs))
    err = np.degrees(np.asarray(got) - psi)
    print(f"angle(frame), whole frame : {n / cpu:7.0f} frames/s CPU ({n / wall:.0f} wall);"
          f" |error| median {np.nanmedian(np.abs(err)):.3f} deg, NaN {np.mean(np.isnan(err)):.1%}")
    cpu, wall = timed(lambda: est.angles(imgs))
    print(f"angles(frames), tracked   : {n / cpu:7.0f} frames/s CPU ({n / wall:.0f} wall)")

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.avi"
        vw = cv2.VideoWriter(
            str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, imgs[0].shape[::-1], isColor=False
        )
        for f in imgs:
            vw.write(f)
        vw.release()
        cpu, wall = timed(lambda: est.video(path))
        print(f"video(path), MJPG decoded : {n / cpu:7.0f} frames/s CPU ({n / wall:.0f} wall)")


if __name__ == "__main__":
    main()
