"""The pictures of the synthetic world in docs/synthetic-world.md, drawn by the world itself.

``python -m evaluation.synthetic.figures OUT_DIR [--seed S] [--session NAME] [--quick]`` (or
``teleop-intent simulate OUT --figures DIR``) simulates one task session and writes

* ``synthetic_frame.png``: a camera frame as rendered, and the same frame with the markers that
  ``ArucoAngleEstimator`` found and the two edge vectors whose angle is ψ_vis;
* ``synthetic_session.png``: ψ, ψ_vis (and where the markers were not seen), the glove's 11
  readings and three Allegro joints of that session.

matplotlib with the Agg backend; nothing is shown on screen.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from estimators.vision import ArucoAngleEstimator
from evaluation.dataset import Session
from evaluation.synthetic.config import SessionKind, WorldConfig
from evaluation.synthetic.world import World, session_seeds, session_specs
from kinematics import DEXMO_JOINTS

__all__ = ["draw_frame", "draw_session", "make_figures"]

FRAME_PNG = "synthetic_frame.png"
SESSION_PNG = "synthetic_session.png"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def simulate_with_frames(
    config: WorldConfig, seed: int, session: str, every: int = 10
) -> tuple[Session, dict[int, NDArray[np.uint8]]]:
    """One task session of the world, and every ``every``-th camera frame of it."""
    specs = session_specs(config)
    seeds = session_seeds(seed, specs)
    names = [s.name for s in specs if s.kind is SessionKind.TASK]
    if session not in names:
        raise ValueError(f"no task session {session!r} in this world; sessions: {', '.join(names)}")
    i = next(k for k, s in enumerate(specs) if s.name == session)
    kept: dict[int, NDArray[np.uint8]] = {}

    def keep(f: int, img: NDArray[np.uint8]) -> None:
        if f % every == 0:
            kept[f] = img.copy()

    s = World(config).simulate(specs[i], seeds[i], on_frame=keep)
    return s, kept


def draw_frame(
    frame: NDArray[np.uint8], estimator: ArucoAngleEstimator, psi: float, path: Path, title: str
) -> Path:
    """The frame, and the frame with the detected markers and their edge vectors."""
    plt = _plt()
    found = estimator.detect(frame)
    psi_vis = estimator.angle(frame)
    e0, e1 = estimator.detector.edge
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    for ax in axes:
        ax.imshow(frame, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        ax.set_axis_off()
    axes[0].set_title(f"rendered camera frame ({frame.shape[1]}×{frame.shape[0]}, grey)")
    ax = axes[1]
    colours = {estimator.object_id: "tab:orange", estimator.reference_id: "deepskyblue"}
    for mid, c in found.items():
        colour = colours.get(mid, "tab:gray")
        ring = np.vstack([c, c[:1]])
        ax.plot(ring[:, 0], ring[:, 1], "-", color=colour, lw=1.2)
        ax.annotate(
            "", xy=c[e1], xytext=c[e0], arrowprops={"arrowstyle": "->", "color": colour, "lw": 2.2}
        )
        label = {estimator.object_id: "object", estimator.reference_id: "hand"}.get(mid, "other")
        ax.text(c[:, 0].mean(), c[:, 1].max() + 14, f"id {mid} ({label})", color=colour,
                ha="center", va="top", fontsize=9, weight="bold",
                bbox={"facecolor": "black", "alpha": 0.55, "pad": 1.5, "edgecolor": "none"})
    ax.set_title(
        f"detected (OpenCV ArUco): ψ_vis = {math.degrees(psi_vis):.2f}°,"
        f" ψ = {math.degrees(psi):.2f}°"
    )
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def draw_session(s: Session, path: Path, seconds: float = 40.0) -> Path:
    """ψ, ψ_vis, glove readings and three Allegro joints of the first ``seconds`` of a session."""
    plt = _plt()
    n = int(np.searchsorted(s.t, s.t[0] + seconds))
    t = s.t[:n]
    fig, axes = plt.subplots(
        3, 1, figsize=(11, 8.2), sharex=True, gridspec_kw={"height_ratios": [1.3, 1, 0.8]}
    )
    ax = axes[0]
    ax.plot(t, np.degrees(s.psi[:n]), color="k", lw=1.2, label="ψ (the object's angle)")
    ax.plot(
        t,
        np.degrees(s.psi_vis[:n]),
        ".",
        color="tab:orange",
        ms=3,
        label="ψ_vis (ArUco, per frame)",
    )
    miss = ~np.isfinite(s.psi_vis[:n])
    if miss.any():
        lo = np.nanmin(np.degrees(s.psi[:n])) - 8
        ax.plot(t[miss], np.full(miss.sum(), lo), "|", color="tab:red", ms=8,
                label=f"no detection ({miss.mean():.1%} of frames)")
    ax.set_ylabel("angle (deg)")
    ax.legend(loc="upper right", fontsize=8, ncol=3)
    ax.set_title(
        f"session {s.name}: {s.object}, {s.meta.get('style', '')} operator, round-trip delay"
        f" {s.meta.get('delay_ms', float('nan')):.0f} ms", fontsize=10
    )
    ax = axes[1]
    palette = plt.get_cmap("tab20").colors
    for j, joint in enumerate(DEXMO_JOINTS):
        ax.plot(
            t, s.q_dhg[:n, j], lw=0.8, label=joint.name, color=palette[(2 * j) % 20 + (j >= 10)]
        )
    ax.set_ylabel("glove (rad)")
    ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7)
    ax = axes[2]
    shown = (
        (12, "joint_12 (thumb rotation)"),
        (13, "joint_13 (thumb)"),
        (0, "joint_0 (index abduction)"),
    )
    for j, name in shown:
        ax.plot(t, s.q_arh[:n, j], lw=1.0, label=name)
    ax.set_ylabel("Allegro (rad)")
    ax.set_xlabel("time (s)")
    ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def make_figures(
    out_dir: str | Path, seed: int = 0, quick: bool = False, session: str = "cuboid_01",
    config: WorldConfig | None = None,
) -> list[Path]:
    """Simulate one session and draw both figures into ``out_dir``; returns their paths."""
    config = config or WorldConfig()
    if quick:
        config = config.quick()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s, frames = simulate_with_frames(config, seed, session)
    cam = config.camera
    est = ArucoAngleEstimator(cam.dictionary, cam.object_marker_id, cam.hand_marker_id)
    # a frame in the first half where the object is well turned and both markers are seen
    half = s.t[0] + s.duration / 2
    candidates = [f for f in frames if s.t[f] <= half and np.isfinite(s.psi_vis[f])]
    best = max(candidates, key=lambda f: abs(s.psi[f])) if candidates else min(frames)
    title = f"{s.name} at t = {s.t[best]:.2f} s (seed {seed})"
    return [
        draw_frame(frames[best], est, float(s.psi[best]), out / FRAME_PNG, title),
        draw_session(s, out / SESSION_PNG),
    ]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m evaluation.synthetic.figures", description=__doc__.splitlines()[0]
    )
    p.add_argument("out_dir", type=Path)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--session", default="cuboid_01")
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)
    for path in make_figures(args.out_dir, args.seed, args.quick, args.session):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
