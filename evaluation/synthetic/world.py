"""The synthetic teleoperation world: sessions a user can believe, in the project's dataset format.

A task session, per simulation step (``WorldConfig.sim_rate_hz``) and then per frame:

1. the operator's intent ψ* (``operator``): move-and-wait goals, style, tremor;
2. the operator's hand (``glove``): grip adjustments (the other five synergies drift on their
   own) and a little independent finger motion; the roll synergy is set — through the
   operator's internal model of the robot, a few per cent off — so that the fingertips turn
   the object to ψ* whatever the rest of the hand does (the coordination of a skilled
   operator, solved by Newton steps on the forward kinematics); read by the glove's encoders;
3. the robot (``correspondence``, ``robot``): the glove packets, turned into Allegro commands by
   the world's true correspondence, cross the delayed link (a uniform delay plus jitter, or
   the delays of an RTT trace or model: ``LinkConfig.rtt``); the joints follow with a lag;
4. the object (``inhand``): ψ from the fingertips' geometry (Pinocchio FK), compliance lag,
   slip, the session's calibration offset;
5. the camera (``camera``): frames rendered with OpenCV — with, where the world's camera has
   them, gross errors of the object marker's angle and bursts of glare that hide it — and
   ψ_vis read from them by ``estimators.vision.ArucoAngleEstimator``, the same code
   ``teleop-intent extract-video`` runs on a user's video.

A mapping session has random hand poses with the robot's paired pose (the correspondence plus a
person's inconsistency in setting both), no object: ψ is NaN throughout, and there is no camera.

Every random draw comes from ``numpy.random.SeedSequence(seed)``, one child per session, so a
dataset is the same, byte for byte, for a seed — however many worker processes made it.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import math
import multiprocessing as mp
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from estimators.vision import ArucoAngleEstimator
from evaluation.dataset import Dataset, Session, load_dataset, save_dataset
from evaluation.synthetic.camera import (
    Camera,
    draw_dropouts,
    draw_effects,
    draw_marker_errors,
    with_glare,
)
from evaluation.synthetic.config import (
    ObjectConfig,
    SessionKind,
    VideoCodec,
    WorldConfig,
    config_to_dict,
)
from evaluation.synthetic.correspondence import GroundTruthMap
from evaluation.synthetic.glove import Hand
from evaluation.synthetic.inhand import object_angle
from evaluation.synthetic.operator import intent_trajectory, random_pose_activations
from evaluation.synthetic.robot import LinkSource, draw_link, link_source, robot_response
from evaluation.synthetic.signals import ou_process
from kinematics import AllegroHand, grasp_angle

__all__ = [
    "GENERATOR",
    "SessionSpec",
    "WorkerStartError",
    "World",
    "session_seeds",
    "session_specs",
    "simulate_dataset",
]

log = logging.getLogger(__name__)

#: Written into ``dataset.json`` as ``meta["generator"]``.
GENERATOR = "teleop-intent synthetic world/1"
#: Largest number of sub-exposures of a motion-blurred marker.
_MAX_SUBFRAMES = 15
#: Arc (rad) between two sub-exposures: fine enough that a marker's corners move < 0.5 px.
_SUBFRAME_ARC = math.radians(0.5)

ProgressArg = bool | Callable[[int, int], None] | None


@dataclass(frozen=True)
class SessionSpec:
    """What one session is: its kind, object, index and name (its seed is its position)."""

    kind: SessionKind
    name: str
    index: int  # within its kind (and object)
    object_index: int = -1  # into WorldConfig.objects; -1 for mapping sessions
    frames: int = 0


def session_specs(config: WorldConfig) -> tuple[SessionSpec, ...]:
    """The sessions of a world, in dataset order: task sessions object by object, then mapping."""
    out = []
    n_task = int(round(config.task_duration_s * config.fps)) + 1
    for oi, obj in enumerate(config.objects):
        for k in range(config.task_sessions_per_object):
            out.append(SessionSpec(SessionKind.TASK, f"{obj.name}_{k:02d}", k, oi, n_task))
    n_map = int(round(config.mapping_duration_s * config.fps)) + 1
    for k in range(config.mapping_sessions):
        out.append(SessionSpec(SessionKind.MAPPING, f"mapping_{k:02d}", k, -1, n_map))
    return tuple(out)


def session_seeds(seed: int, specs: tuple[SessionSpec, ...]) -> list[np.random.SeedSequence]:
    """One SeedSequence per session: task sessions and mapping sessions from separate roots, so
    that the number of one kind does not change the other's data."""
    task_root, map_root = np.random.SeedSequence(seed).spawn(2)
    n_task = sum(s.kind is SessionKind.TASK for s in specs)
    n_map = len(specs) - n_task
    task, mapping = iter(task_root.spawn(n_task)), iter(map_root.spawn(n_map))
    return [next(task) if s.kind is SessionKind.TASK else next(mapping) for s in specs]


class World:
    """The world's fixed parts (hand, robot, correspondence, the operator's internal models),
    and the simulation of one session.

    Parameters
    ----------
    config : WorldConfig
    """

    def __init__(self, config: WorldConfig) -> None:
        self.config = config
        self.allegro = AllegroHand()
        self.hand = Hand(config.glove)
        self.truth = GroundTruthMap(config.mapping, self.allegro.lower, self.allegro.upper)
        self.dt = 1.0 / config.sim_rate_hz
        self.step = int(round(config.sim_rate_hz / config.fps))  # simulation steps per frame

    @cached_property
    def rtt_source(self) -> LinkSource | None:
        """The RTT trace or model of ``config.link.rtt``, read once (None for ``""``).

        Raises
        ------
        evaluation.delay.TraceError
            A trace file that is missing or cannot be used (its message names the file).
        """
        return link_source(self.config.link)

    # -- the hand's geometry -------------------------------------------------------------------
    def grasp_angle_of_glove(self, glove: NDArray[np.float64]) -> NDArray[np.float64]:
        """θ (rad) of the robot's fingertips for glove angles (n, 11), through the true map."""
        q = self.truth(np.clip(glove, self.hand.lower, self.hand.upper))
        return np.asarray(grasp_angle(self.allegro.fingertips(np.atleast_2d(q))))

    @cached_property
    def _operator_models(self) -> dict[str, dict[str, Any]]:
        """Per object: the operator's internal model (rotation activation ↔ θ) and the grasp."""
        return {o.name: self._operator_model(o) for o in self.config.objects}

    def _operator_model(self, obj: ObjectConfig) -> dict[str, Any]:
        """θ of the robot's fingertips along the roll synergy at the object's grasp: the
        grasp's θ (ψ = 0 there) and the monotone stretch of θ(roll) the operator can use."""
        base = self.hand.grasp_activation(obj)  # (k,)
        grid = obj.grasp_roll + np.linspace(-3.0, 3.0, 601)  # activations of the roll synergy
        acts = np.tile(base, (grid.size, 1))
        acts[:, 0] = grid
        theta = self.grasp_angle_of_glove(self.hand.posture(acts))  # (601,)
        i0 = int(np.argmin(np.abs(grid - obj.grasp_roll)))
        theta_grasp = float(theta[i0])
        # the monotone stretch around the grasp (θ falls as the roll activation grows)
        d = np.diff(theta)
        lo = i0
        while lo > 0 and d[lo - 1] < 0:
            lo -= 1
        hi = i0
        while hi < len(d) and d[hi] < 0:
            hi += 1
        if hi - lo < 20:
            raise RuntimeError(
                f"{obj.name}: the roll synergy does not turn the grasp angle monotonically"
            )
        roll_table = grid[lo : hi + 1][::-1].copy()  # ascending θ for np.interp: reversed
        theta_table = theta[lo : hi + 1][::-1].copy()
        return {
            "base": base,
            "theta_grasp": theta_grasp,
            "theta_table": theta_table,
            "roll_table": roll_table,
        }

    def _solve_roll(
        self, model: dict[str, Any], theta_target: NDArray[np.float64], others: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The roll activation that gives the grasp angle ``theta_target`` (n,) while the rest of
        the hand is at ``others`` (n, 11) — the operator's coordination. Newton steps on the
        forward kinematics (numerical slope, steps of at most 0.5), at every 4th simulation
        step, interpolated between (the rest of the hand moves slowly)."""
        n = theta_target.shape[0]
        sub = np.unique(np.r_[np.arange(0, n, 4), n - 1])
        L1 = self.hand.loadings[:, 0]
        lo, hi = model["roll_table"].min(), model["roll_table"].max()
        roll = np.interp(theta_target[sub], model["theta_table"], model["roll_table"])
        target = theta_target[sub]
        h = 1e-3
        for _ in range(4):
            theta = self.grasp_angle_of_glove(others[sub] + roll[:, None] * L1)
            miss = float(np.max(np.abs(theta - target))) if theta.size else 0.0
            slope = (self.grasp_angle_of_glove(others[sub] + (roll + h)[:, None] * L1) - theta) / h
            slope = np.minimum(slope, -0.02)  # θ falls with the roll; never divide by ~0
            roll = np.clip(roll - np.clip((theta - target) / slope, -0.5, 0.5), lo, hi)
        log.debug("roll solver: largest miss %.3f deg before the last Newton step", math.degrees(miss))
        return np.interp(np.arange(n), sub, roll)

    # -- sessions ------------------------------------------------------------------------------
    def simulate(
        self,
        spec: SessionSpec,
        seed: np.random.SeedSequence,
        video: Path | None = None,
        codec: VideoCodec = VideoCodec.MJPG,
        report: Callable[[int], None] | None = None,
        on_frame: Callable[[int, NDArray[np.uint8]], None] | None = None,
    ) -> Session:
        """Simulate one session.

        Parameters
        ----------
        spec : SessionSpec
        seed : numpy.random.SeedSequence
            The session's seed (``session_seeds`` gives each session of a world its own).
        video : Path, optional
            Write the camera frames there.
        codec : VideoCodec
        report : callable, optional
            ``report(k)`` after every k frames rendered (progress).
        on_frame : callable, optional
            ``on_frame(index, frame)`` with every camera frame (e.g. to keep one for a figure).
        """
        if spec.kind is SessionKind.MAPPING:
            s = self._mapping_session(spec, seed)
            if report:
                report(spec.frames)
            return s
        return self._task_session(spec, seed, video, codec, report, on_frame)

    def _task_session(
        self,
        spec: SessionSpec,
        seed: np.random.SeedSequence,
        video: Path | None,
        codec: VideoCodec,
        report: Callable[[int], None] | None,
        on_frame: Callable[[int, NDArray[np.uint8]], None] | None = None,
    ) -> Session:
        cfg = self.config
        obj = cfg.objects[spec.object_index]
        style = cfg.operator.styles[(spec.index + spec.object_index) % len(cfg.operator.styles)]
        # the 9th stream draws the marker faults: the first eight are the same as with 8 children
        r_intent, r_hand, r_glove, r_link, r_robot, r_obj, r_cam, r_fx, r_fault = (
            np.random.default_rng(s) for s in seed.spawn(9)
        )
        dt, step = self.dt, self.step
        n_frames = spec.frames
        n = (n_frames - 1) * step + 1  # simulation steps; frame f is step f * step
        model = self._operator_models[obj.name]

        # 1. intent
        intent = intent_trajectory(cfg.operator, style, (n - 1) * dt, cfg.sim_rate_hz, r_intent)
        t_sim = intent.t[:n]
        psi_star = intent.psi[:n]

        # 2. the hand: the other synergies drift (grip adjustments), the fingers move a little
        #    on their own, and the roll synergy is set by the operator's internal model so that
        #    the fingertips turn the object to ψ* whatever the rest of the hand does
        k = self.hand.k
        acts = np.empty((n, k))
        std = np.asarray(cfg.glove.task_synergy_std)
        drift = ou_process(n, dt, cfg.glove.task_synergy_tau_s, std, r_hand)  # (n, k - 1)
        bound = cfg.glove.task_synergy_bound * std  # the object bounds the grip
        acts[:, 1:] = model["base"][1:] + bound * np.tanh(drift / np.maximum(bound, 1e-12))
        independent = self.hand.independent(n, dt, r_hand)
        # the hand without its roll synergy: rest, grip adjustments, independent finger motion
        others = self.hand.rest + acts[:, 1:] @ self.hand.loadings[:, 1:].T + independent  # (n, 11)
        # the operator's idea of how far the object turns per rad of the fingertips' line
        error = cfg.operator.inverse_model_error * r_hand.standard_normal()
        model_gain = obj.lever_gain * (1.0 + error)
        acts[:, 0] = self._solve_roll(model, model["theta_grasp"] + psi_star / model_gain, others)
        posture = self.hand.rest + acts @ self.hand.loadings.T + independent  # (n, 11)
        glove_true = np.clip(posture, self.hand.lower, self.hand.upper)
        glove = self.hand.read(glove_true, r_glove)  # (n, 11): what each packet carries

        # 3. link and robot
        link = draw_link(cfg.link, n, dt, r_link, self.rtt_source)
        command = self.truth(glove)  # (n, 16)
        q_true = robot_response(cfg.robot, command, t_sim, link.packet_delay_s,
                                self.allegro.lower, self.allegro.upper, r_robot)

        # 4. the object
        tips = self.allegro.fingertips(q_true)  # (n, 4, 3) m, palm frame
        theta = np.asarray(grasp_angle(tips))
        offset = math.radians(cfg.calibration_offset_deg) * float(r_obj.standard_normal())
        motion = object_angle(theta, model["theta_grasp"], obj, dt, offset)

        # sample at the frames
        fi = np.arange(n_frames) * step
        t = fi / cfg.sim_rate_hz
        encoder = cfg.robot.encoder_noise * r_robot.standard_normal((n_frames, 16))
        q_arh = np.clip(q_true[fi] + encoder, self.allegro.lower, self.allegro.upper)
        psi = motion.psi[fi]

        # 5. camera: the object marker sits where the fingertips' centroid projects
        cam_cfg = cfg.camera
        camera = Camera(cam_cfg, obj, r_cam)
        centroid = tips[fi].mean(axis=1)  # (F, 3)
        c0 = centroid[0] if n_frames else np.zeros(3)
        # camera in front of the palm, looking at it: image right = palm +y, image up = palm +z
        obj_uv = camera.object_uv + cam_cfg.px_per_m * np.stack(
            [centroid[:, 1] - c0[1], -(centroid[:, 2] - c0[2])], axis=1
        )
        fx = draw_effects(cam_cfg, n_frames, cfg.fps, r_fx, camera.hand_uv, obj_uv)
        marker_error = draw_marker_errors(cam_cfg, n_frames, r_fault)  # (F,) rad, 0 mostly
        glare = draw_dropouts(cam_cfg, n_frames, cfg.fps, r_fault)  # (F,) bool
        fx = with_glare(cam_cfg, fx, glare, obj_uv)
        half = cam_cfg.exposure_s / 2.0
        psi_lo = np.interp(t - half, t_sim, motion.psi)
        psi_hi = np.interp(t + half, t_sim, motion.psi)
        n_sub = np.clip(
            np.ceil(np.abs(psi_hi - psi_lo) / _SUBFRAME_ARC).astype(int) + 1, 1, _MAX_SUBFRAMES
        )

        estimator = ArucoAngleEstimator(
            cam_cfg.dictionary, cam_cfg.object_marker_id, cam_cfg.hand_marker_id
        )
        writer = None
        if video is not None:
            writer = _VideoWriter(video, codec, cfg.fps, cam_cfg.width, cam_cfg.height)

        def frames():
            for f in range(n_frames):
                if n_sub[f] == 1:
                    sub = psi[f : f + 1]
                else:
                    sub = np.interp(t[f] + np.linspace(-half, half, n_sub[f]), t_sim, motion.psi)
                img = camera.render(sub, obj_uv[f], fx, f, float(marker_error[f]))
                if writer is not None:
                    writer.write(img)
                if on_frame is not None:
                    on_frame(f, img)
                if report and (f + 1) % 60 == 0:
                    report(60)
                yield img

        try:
            psi_vis = estimator.angles(frames())  # the same code as extract-video
        finally:
            if writer is not None:
                writer.close()
        if report:
            report(n_frames % 60)

        missing = ~np.isfinite(psi_vis)
        link_meta: dict[str, Any] = {}  # with LinkConfig.rtt: the spread of the packet delays and their source
        if cfg.link.rtt:
            link_meta = {
                "delay_p95_ms": round(float(np.percentile(link.packet_delay_s, 95)) * 1000.0, 3),
                "delay_max_ms": round(float(np.max(link.packet_delay_s)) * 1000.0, 3),
                "link_rtt": cfg.link.rtt,
            }
        meta = {
            "kind": SessionKind.TASK.value,
            "object": obj.name,
            "shape": obj.shape.value,
            "style": style.style.value,
            "delay_ms": round(link.delay_s * 1000.0, 3),
            "delay_jitter_ms": round(float(np.std(link.packet_delay_s)) * 1000.0, 3),
            **link_meta,
            "calibration_offset_deg": round(math.degrees(offset), 4),
            "no_detection_fraction": round(float(np.mean(missing)), 4),
            "occluded_fraction": round(float(np.mean(fx.occluded > 0)), 4),
            "glare_fraction": round(float(np.mean(glare)), 4),
            "marker_error_fraction": round(float(np.mean(marker_error != 0)), 4),
            "slip_deg_max": round(math.degrees(float(np.max(np.abs(motion.slip)))), 3),
            "tremor_hz": round(intent.tremor_hz, 3),
            "goals": len(intent.goals),
            "duration_s": round(float(t[-1]), 6),
        }
        if video is not None:
            meta["video"] = f"videos/{video.name}"
        return Session(
            t=t,
            psi=psi,
            q_dhg=glove[fi],
            q_arh=q_arh,
            psi_vis=psi_vis,
            object=obj.name,
            name=spec.name,
            meta=meta,
        )

    def _mapping_session(self, spec: SessionSpec, seed: np.random.SeedSequence) -> Session:
        cfg = self.config
        r_pose, r_hand, r_glove, r_pair = (np.random.default_rng(s) for s in seed.spawn(4))
        n = spec.frames
        dt = 1.0 / cfg.fps
        std = np.asarray(cfg.glove.mapping_synergy_std)
        acts = random_pose_activations(std, (n - 1) * dt, cfg.fps, r_pose)[:n]
        glove_true = np.clip(self.hand.posture(acts) + self.hand.independent(n, dt, r_hand),
                             self.hand.lower, self.hand.upper)
        glove = self.hand.read(glove_true, r_glove)
        # the robot's paired pose: what corresponds, as a person sets it (inconsistently)
        eta = ou_process(
            n,
            dt,
            cfg.mapping.inconsistency_tau_s,
            np.full(16, cfg.mapping.inconsistency_std),
            r_pair,
        )
        q = np.clip(self.truth(glove_true) + eta, self.allegro.lower, self.allegro.upper)
        q = np.clip(
            q + cfg.robot.encoder_noise * r_pair.standard_normal(q.shape),
            self.allegro.lower,
            self.allegro.upper,
        )
        t = np.arange(n) / cfg.fps
        meta = {
            "kind": SessionKind.MAPPING.value,
            "object": "none",
            "inconsistency_rad": cfg.mapping.inconsistency_std,
            "duration_s": round(float(t[-1]), 6),
        }
        return Session(
            t=t,
            psi=np.full(n, np.nan),
            q_dhg=glove,
            q_arh=q,
            object="none",
            name=spec.name,
            meta=meta,
        )


class _VideoWriter:
    """Grey frames into a video file that ``cv2.VideoCapture`` reads back."""

    def __init__(self, path: Path, codec: VideoCodec, fps: float, width: int, height: int) -> None:
        import cv2

        self._w = cv2.VideoWriter(
            str(path), cv2.VideoWriter_fourcc(*codec.fourcc), fps, (width, height), isColor=False
        )
        if not self._w.isOpened():
            raise RuntimeError(f"this OpenCV build cannot write {codec.value} video to {path}")

    def write(self, frame: NDArray[np.uint8]) -> None:
        self._w.write(frame)

    def close(self) -> None:
        self._w.release()


# -- parallel generation -------------------------------------------------------------------------
_WORKER: dict[str, Any] = {}


def _init_worker(config: WorldConfig, queue: Any) -> None:
    import cv2

    cv2.setNumThreads(1)  # one process per core: no thread oversubscription
    _WORKER["world"] = World(config)
    _WORKER["queue"] = queue


def _run_in_worker(
    spec: SessionSpec, seed: np.random.SeedSequence, video: Path | None, codec: VideoCodec
) -> Session:
    q = _WORKER["queue"]
    report = (lambda k: q.put(k)) if q is not None else None
    return _WORKER["world"].simulate(spec, seed, video, codec, report)


class WorkerStartError(RuntimeError):
    """The worker processes could not start (see the message for the usual cause)."""


def _workers(requested: int | None, n_sessions: int) -> int:
    if requested is not None:
        if requested < 1:
            raise ValueError(f"workers must be >= 1, got {requested}")
        return min(requested, max(n_sessions, 1))
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(cores, n_sessions))


def simulate_dataset(
    config: WorldConfig | None = None,
    seed: int = 0,
    out: str | os.PathLike[str] | None = None,
    quick: bool = False,
    progress: ProgressArg = None,
    workers: int | None = None,
    video: bool | VideoCodec | str = False,
    overwrite: bool = False,
) -> Dataset:
    """Simulate the synthetic teleoperation dataset.

    Parameters
    ----------
    config : WorldConfig, optional
        The world (default ``WorldConfig()``: 3 objects × 4 sessions × 60 s at 30 fps, and 3
        mapping sessions of 60 s).
    seed : int
        The seed of every random draw. Default 0.
    out : path, optional
        Write the dataset there (a folder: ``dataset.json`` and one ``.npz`` per session).
    quick : bool
        Use ``config.quick()``: the small size for tests.
    progress : bool, callable or None
        None or True: a bar on stderr (``models.progress``), drawn only when stderr is a
        terminal; False: none; a callable: called as ``progress(frames_done, frames_total)``
        instead of a bar.
    workers : int, optional
        Worker processes (default: the cores available, at most one per session). 1 runs in
        this process. The data do not depend on it. Workers are started with ``spawn``: a
        script that calls this with more than one worker needs the usual
        ``if __name__ == "__main__":`` guard.
    video : bool, VideoCodec or str
        Also write each task session's camera frames as ``out/videos/<session>.avi`` (True:
        Motion-JPEG; or a ``VideoCodec``). Needs ``out``.
    overwrite : bool
        Replace a non-empty ``out``.

    Returns
    -------
    Dataset
        The sessions, with ``meta``: generator, seed, quick, and the world's config.
    """
    config = config or WorldConfig()
    if quick:
        config = config.quick()
    codec: VideoCodec | None
    if video is False or video is None:
        codec = None
    elif video is True:
        codec = VideoCodec.MJPG
    else:
        codec = VideoCodec(video)
    if codec is not None and out is None:
        raise ValueError("video needs an output folder (out=...)")
    out_path = Path(out) if out is not None else None
    taken = out_path is not None and out_path.exists()
    if taken and (not out_path.is_dir() or any(out_path.iterdir())) and not overwrite:
        raise FileExistsError(
            f"{out_path} exists and is not empty; pass overwrite=True (CLI: --force)"
        )

    if config.link.rtt and not config.link.rtt_is_model:
        link_source(config.link)  # a bad trace file is said here, not in a worker process

    specs = session_specs(config)
    seeds = session_seeds(seed, specs)
    total = sum(s.frames for s in specs)
    staging = None  # videos are written here, then moved into out/videos once it is saved
    if codec is not None:
        staging = Path(tempfile.mkdtemp(prefix=".videos.", dir=out_path.parent))
    videos = [
        staging / f"{s.name}.avi" if staging is not None and s.kind is SessionKind.TASK else None
        for s in specs
    ]
    n_workers = _workers(workers, len(specs))
    codec_ = codec or VideoCodec.MJPG  # (used only where a video is written)
    t0 = time.perf_counter()
    done = 0
    bar = None  # the bar drawn here; none for a callable, which shows what it likes
    tick: Callable[[int, int], None] | None = None  # told (frames done, frames in all)
    if callable(progress):
        tick = progress
    elif (progress is None or progress) and sys.stderr.isatty():
        # the bar itself stays silent off a terminal; asked only on one, so that a simulation
        # in a log or a test does not import models (and with it torch) for a bar never drawn
        from models.progress import progress_bar

        bar = progress_bar(total, "simulate", unit="frame")

        def advance(done: int, _total: int) -> None:
            bar.update(done - bar.n)

        tick = advance
    try:
        if n_workers == 1:
            world = World(config)

            def report(k: int) -> None:
                nonlocal done
                done += k
                if tick:
                    tick(done, total)

            sessions = [
                world.simulate(s, sd, v, codec_, report) for s, sd, v in zip(specs, seeds, videos)
            ]
        else:
            # spawn: a fresh interpreter per worker. fork would copy this process's threads'
            # state — OpenCV's thread pool among them — and can deadlock the workers
            ctx = mp.get_context("spawn")
            queue = ctx.Queue() if tick else None
            # longest sessions first, so that the last to finish are short
            order = sorted(range(len(specs)), key=lambda i: -specs[i].frames)
            results: dict[int, Session] = {}
            with cf.ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=_init_worker,
                                        initargs=(config, queue)) as pool:
                futures = {
                    pool.submit(_run_in_worker, specs[i], seeds[i], videos[i], codec_): i
                    for i in order
                }
                pending = set(futures)
                while pending:
                    finished, pending = cf.wait(
                        pending, timeout=0.2, return_when=cf.FIRST_COMPLETED
                    )
                    if queue is not None:
                        while not queue.empty():
                            done += queue.get()
                        tick(min(done, total), total)
                    for fut in finished:
                        try:
                            results[futures[fut]] = fut.result()
                        except cf.process.BrokenProcessPool as exc:
                            raise WorkerStartError(
                                "the worker processes of simulate_dataset stopped before"
                                " finishing. If you call it from a script, put the call under"
                                " `if __name__ == \"__main__\":` (worker processes import the"
                                " script again), or pass workers=1"
                            ) from exc
            sessions = [results[i] for i in range(len(specs))]
            if tick and done < total:  # the last reports may still be in the queue
                tick(total, total)
        elapsed = time.perf_counter() - t0
        log.info(
            "simulated %d sessions (%d frames) in %.1f s with %d worker(s)",
            len(specs),
            total,
            elapsed,
            n_workers,
        )
        ds = Dataset(
            name=config.name,
            fps=config.fps,
            sessions=tuple(sessions),
            meta={
                "generator": GENERATOR,
                "seed": int(seed),
                "quick": bool(quick),
                "config": config_to_dict(config),
            },
        )
        if out_path is not None:
            save_dataset(ds, out_path, overwrite=overwrite)
            if staging is not None:
                (out_path / "videos").mkdir(exist_ok=True)
                for v in videos:
                    if v is not None:
                        shutil.move(str(v), str(out_path / "videos" / v.name))
            ds = load_dataset(out_path)
        return ds
    finally:
        if bar is not None:
            bar.close()
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
