"""The ``teleop-intent`` command line (also ``python -m evaluation``).

Every user error (a bad file, field or option) ends with exit code 2 and one line on stderr
that names it; ``--debug`` shows the traceback instead. Subcommands import their modules only
when run, so ``teleop-intent --help`` is fast.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from evaluation.dataset import DatasetError

__all__ = ["CLIError", "build_parser", "main"]

PROG = "teleop-intent"


class CLIError(Exception):
    """A user error found by the command line itself (bad option value, refused output)."""


# -- info --------------------------------------------------------------------------------------
def _cmd_info(args: argparse.Namespace) -> int:
    import numpy as np

    from evaluation.dataset import load_dataset

    ds = load_dataset(args.dataset)
    rows = []
    for s in ds.sessions:
        vis = s.psi_vis
        rows.append(
            {
                "session": s.name,
                "object": s.object,
                "frames": len(s),
                "seconds": round(s.duration, 3),
                "arrays": ",".join(k for k in ("q_dhg", "q_arh", "psi_vis") if s.has(k)) or "-",
                "psi_nan": round(float(np.mean(np.isnan(s.psi))), 4),
                "vis_nan": None if vis is None else round(float(np.mean(np.isnan(vis))), 4),
            }
        )
    if args.json:
        print(json.dumps({"name": ds.name, "fps": ds.fps, "sessions": rows}, indent=2))
        return 0
    print(f"dataset {ds.name!r}: {len(ds)} sessions at {ds.fps:g} fps, objects {', '.join(ds.objects)}")
    head = ["session", "object", "frames", "seconds", "arrays", "psi_nan", "vis_nan"]
    table = [head] + [[("-" if r[h] is None else str(r[h])) for h in head] for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(head))]
    for row in table:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths)))
    return 0


# -- kinematics --------------------------------------------------------------------------------
def _cmd_fk(args: argparse.Namespace) -> int:
    import numpy as np

    from kinematics import FINGERS, AllegroHand, grasp_angle

    hand = AllegroHand(args.side)
    if args.q is None:
        q = np.zeros(16)
    else:
        try:
            q = np.array([float(v) for v in args.q.split(",")])
        except ValueError:
            raise CLIError(f"--q: {args.q!r} is not 16 comma-separated numbers") from None
        if q.shape != (16,):
            raise CLIError(f"--q: needs 16 joint angles (joint_0.0 … joint_15.0), got {q.size}")
    clipped = hand.clip(q)
    if not np.array_equal(clipped, q):
        print("note: joint angles clipped to the Allegro limits", file=sys.stderr)
    tips = hand.fingertips(clipped)
    print(f"{hand!r}")
    for name, p in zip(FINGERS, tips):
        print(f"  {name:<7} tip  x={p[0]: .4f}  y={p[1]: .4f}  z={p[2]: .4f}  m")
    print(f"  grasp angle theta = {np.degrees(grasp_angle(tips)):.2f} deg")
    return 0


# -- synthetic world ---------------------------------------------------------------------------
def _cmd_simulate(args: argparse.Namespace) -> int:
    import time

    from evaluation.synthetic import VideoCodec, WorldConfig, simulate_dataset

    if args.workers is not None and args.workers < 1:
        raise CLIError(f"--workers: must be >= 1, got {args.workers}")
    video = VideoCodec(args.video_codec) if args.video else False
    t0 = time.perf_counter()
    file = _config_file(args)
    world = file.world if file is not None and file.world is not None else WorldConfig()
    ds = simulate_dataset(
        world,
        seed=args.seed,
        out=args.out,
        quick=args.quick,
        workers=args.workers,
        video=video,
        overwrite=args.force,
    )
    elapsed = time.perf_counter() - t0
    task = ds.where(kind="task")
    frames = sum(len(s) for s in ds)
    print(
        f"wrote {len(ds)} sessions ({len(task)} task, {len(ds) - len(task)} mapping;"
        f" {frames} frames) to {args.out} in {elapsed:.1f} s"
    )
    head = ["session", "object", "style", "delay_ms", "no_detection"]
    rows = [
        [s.name, s.object, str(s.meta.get("style", "-")), f"{s.meta['delay_ms']:.1f}",
         f"{s.meta['no_detection_fraction']:.3f}"]
        for s in task
    ]
    table = [head, *rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(head))]
    for r in table:
        print("  " + "  ".join(c.ljust(w) for c, w in zip(r, widths)))
    if args.video:
        print(f"camera videos ({video.value}): {Path(args.out) / 'videos'}")
    if args.figures is not None:
        from evaluation.synthetic.figures import make_figures

        for path in make_figures(args.figures, seed=args.seed, quick=args.quick):
            print(f"figure: {path}")
    return 0


def _cmd_extract_video(args: argparse.Namespace) -> int:
    from estimators.vision import ArucoAngleEstimator, smooth_runs
    from evaluation.dataset import Session

    out = Path(args.out)
    if out.suffix.lower() != ".csv":
        raise CLIError(f"--out: {out} must be a .csv file (a session CSV)")
    if out.exists() and not args.force:
        raise CLIError(f"--out: {out} exists; pass --force to replace it")
    if args.smooth < 1 or args.smooth % 2 == 0:
        raise CLIError(f"--smooth: must be an odd number of frames >= 1, got {args.smooth}")
    est = ArucoAngleEstimator(
        dictionary=args.dictionary,
        object_id=args.object_id,
        reference_id=args.reference_id,
        calibration=args.calibration,
    )
    import warnings

    from estimators.vision import VideoReadWarning

    with warnings.catch_warnings():  # said below in one line, not as a Python warning
        warnings.simplefilter("ignore", VideoReadWarning)
        r = est.scan_video(args.video)
    if r.problem:
        print(f"note: {args.video}: {r.problem}; the {len(r.t)} frames read are kept", file=sys.stderr)
    psi = smooth_runs(r.psi, args.smooth)
    session = Session(t=r.t, psi=psi, psi_vis=r.psi, object=args.object, name=out.stem)
    has_ref = args.reference_id is not None
    relative = f"relative to marker {args.reference_id}" if has_ref else "to the image x axis"
    undistorted = f"; corners undistorted with {args.calibration}" if args.calibration else ""
    missing = 1.0 - r.detected_fraction
    comments = [
        f"teleop-intent extract-video {Path(args.video).name}",
        f"video: {args.video} ({len(r.t)} frames, {r.fps:g} fps); dictionary {args.dictionary};"
        f" object marker {args.object_id}, {relative}{undistorted}",
        "psi_vis: angle of the object marker's top edge (corners 0 -> 1), rad, counter-clockwise"
        f" as seen; NaN where a marker was not found ({missing:.1%} of frames);"
        f" ids seen {list(r.ids_seen)}",
        f"psi: psi_vis smoothed by a centred moving average of {args.smooth} frames within each"
        " run of detected frames (this recording has no other reference); NaN where psi_vis is"
        " NaN: never interpolated across a gap",
    ]
    session.to_csv(out, comments=comments)
    ref_frames = r.reference_frames if has_ref else "-"
    print(
        f"wrote {out}: {len(r.t)} frames, psi_vis found in {r.detected_fraction:.1%}"
        f" (object marker in {r.object_frames}, reference in {ref_frames})"
    )
    if missing > 0.5:
        print(f"note: psi_vis is missing in {missing:.0%} of the frames", file=sys.stderr)
    return 0


# -- parser ------------------------------------------------------------------------------------
# -- evaluate / run --------------------------------------------------------------------------
def _int_list(text: str, option: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise CLIError(f"{option}: {text!r} is not a comma-separated list of integers") from None
    if not vals or any(v < 1 for v in vals):
        raise CLIError(f"{option}: needs integers >= 1, got {text!r}")
    return vals


def _float_list(text: str, option: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise CLIError(f"{option}: {text!r} is not a comma-separated list of numbers") from None
    if not vals or any(not v > 0 for v in vals):
        raise CLIError(f"{option}: needs positive numbers, got {text!r}")
    return vals


def _config_file(args: argparse.Namespace):
    """The ``--config`` file, read and validated (None without the option)."""
    if getattr(args, "config", None) is None:
        return None
    from evaluation.config import read_config

    return read_config(args.config)


def _run_config(args: argparse.Namespace, file=None):
    """RunConfig from its defaults, then the ``--config`` file's [run] table, then the options."""
    from evaluation.runner import RunConfig

    kw = dict(file.run) if file is not None else {}
    for name in ("preset", "seed", "device"):
        if getattr(args, name) is not None:
            kw[name] = getattr(args, name)
    if args.lookahead:
        kw["lookaheads"] = _int_list(args.lookahead, "--lookahead")
    if args.models:
        kw["models"] = tuple(m.strip() for m in args.models.split(",") if m.strip())
    if args.delay_ms:
        kw["delay_ms"] = _float_list(args.delay_ms, "--delay-ms")
    if kw.get("preset") == "quick":  # smaller statistics for the first look, unless the file sets them
        kw.setdefault("bootstrap_reps", 200)
        kw.setdefault("timing_steps", 500)
    return RunConfig(**kw)


def _training_folder(args: argparse.Namespace, fingerprint: dict) -> tuple[Path, bool]:
    """The folder of training states (``--checkpoints`` or ``OUT.training``) and whether the
    user named it; checks ``--resume`` against what is there."""
    import shutil

    explicit = args.checkpoints is not None
    folder = args.checkpoints if explicit else args.out.with_name(args.out.name + ".training")
    option = "--checkpoints" if explicit else f"training state {folder}"
    stamp = folder / "run.json"
    has_state = folder.is_dir() and any(folder.iterdir())
    if args.resume:
        if not stamp.is_file():
            raise CLIError(f"--resume: {folder} holds no interrupted run to continue (no run.json)")
        try:
            old = json.loads(stamp.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise CLIError(f"--resume: {stamp} is damaged ({exc}); delete {folder} and start afresh") from None
        if old != fingerprint:
            keys = sorted(k for k in set(old) | set(fingerprint) if old.get(k) != fingerprint.get(k))
            raise CLIError(
                f"--resume: {folder} is the state of another run (differs in {', '.join(keys)});"
                " use the same options, or drop --resume to start afresh"
            )
        return folder, explicit
    if has_state:
        if not args.force:
            raise CLIError(
                f"{option}: {folder} holds the training state of an unfinished run; pass --resume to"
                " continue it or --force to start afresh"
            )
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)
    stamp.write_text(json.dumps(fingerprint, indent=1) + "\n", encoding="utf-8")
    return folder, explicit


def _benchmark(args: argparse.Namespace, folder: Path, run):
    """Run ``run(checkpoints, resume)``; on Ctrl-C say what was not finished and what is kept.

    Any other error of a fresh run removes the default training folder it made: only an
    interrupted run leaves one behind, to be resumed."""
    import shutil

    from evaluation.runner import RunInterrupted

    try:
        results = run(folder, args.resume)
    except RunInterrupted as exc:
        raise KeyboardInterrupt(
            f"{exc}\n{PROG}: not written: the report ({args.out} is as it was). The trainings finished so"
            f" far and the last epoch of an interrupted one are in {folder}: run the same command with"
            " --resume to continue"
        ) from None
    except BaseException:
        if not args.resume and args.checkpoints is None:
            shutil.rmtree(folder, ignore_errors=True)
        raise
    return results


def _check_out(out: Path, force: bool) -> None:
    from evaluation._io import refuse_non_empty

    try:
        refuse_non_empty(out, force, "pass --force to replace it")
    except FileExistsError as exc:
        raise CLIError(f"--out: {exc}") from None


def _show(results, out: Path, quiet: bool) -> None:
    print(f"report: {out / 'index.html'}  (also report.md, results.json, results.csv, figures/)")
    ms = sorted({1, *(e["lookahead"] for e in results.delay.get("entries", []))})
    for m in ms:
        rows = results.table(m)[:5]
        if not rows:
            continue
        st = results.statistics.get(str(m), {})
        inc = set(st.get("mcs", {}).get("included", []))
        print(f"m = {m} ({m / results.dataset['fps'] * 1000:.0f} ms ahead), leading models:")
        for r in rows:
            key = f"{r['model']}/{r['stream']}"
            print(
                f"  {key:<26} RMSE {r['rmse_deg']:6.3f} deg  skill {r['skill']:6.3f}"
                f"  step {r['step_us_p50']:8.1f} us  {'in MCS' if key in inc else ''}"
            )
    print(f"wall time {results.wall_s:.1f} s")
    by_reason: dict[str, list[str]] = {}
    for sk in results.skipped:  # said even with --quiet: a model missing from the tables is news
        who = sk["model"] if sk["stream"] == "-" else f"{sk['model']}/{sk['stream']}"
        by_reason.setdefault(sk["reason"], []).append(who)
    for reason, who in by_reason.items():
        more = f" and {len(who) - 6} more" if len(who) > 6 else ""
        print(f"note: skipped {', '.join(who[:6])}{more}: {reason}", file=sys.stderr)


def _fingerprint(command: str, config, **extra) -> dict:
    """What a ``--resume`` must find unchanged."""
    from dataclasses import asdict

    return {"command": command, "config": json.loads(json.dumps(asdict(config), default=str)), **extra}


def _finish(results, args: argparse.Namespace, folder: Path, explicit: bool) -> int:
    import shutil

    from evaluation.report import write_report

    out = write_report(results, args.out, force=args.force)
    if not explicit:  # the report is complete: the default training folder has done its job
        shutil.rmtree(folder, ignore_errors=True)
    _show(results, out, args.quiet)
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from evaluation.dataset import load_dataset
    from evaluation.runner import run_benchmark

    config = _run_config(args, _config_file(args))
    _check_out(args.out, args.force)
    ds = load_dataset(args.dataset)
    test = load_dataset(args.test) if args.test is not None else None
    progress = not args.quiet and sys.stderr.isatty()
    fp = _fingerprint(
        "evaluate", config, dataset=str(args.dataset.resolve()), test=None if test is None else str(args.test.resolve())
    )

    def run(folder: Path, resume: bool):
        return run_benchmark(ds, config, test_dataset=test, progress=progress, checkpoints=folder, resume=resume)

    folder, explicit = _training_folder(args, fp)
    results = _benchmark(args, folder, run)
    return _finish(results, args, folder, explicit)


def _cmd_run(args: argparse.Namespace) -> int:
    import time

    from evaluation.runner import run_benchmark
    from evaluation.synthetic import config_to_dict, simulate_dataset

    file = _config_file(args)
    config = _run_config(args, file)
    _check_out(args.out, args.force)
    progress = not args.quiet and sys.stderr.isatty()
    world = file.world if file is not None and file.world is not None else _world_for(config.preset)
    fp = _fingerprint("run", config, world=json.loads(json.dumps(config_to_dict(world))))
    folder, explicit = _training_folder(args, fp)  # checked before the minute of simulation

    def run(folder: Path, resume: bool):
        t0 = time.perf_counter()
        if progress:
            print(f"simulating the synthetic dataset ({world.name}) ...", file=sys.stderr)
        try:
            ds = simulate_dataset(world, seed=config.seed, progress=progress)
        except KeyboardInterrupt:
            raise KeyboardInterrupt("interrupted while simulating the dataset; nothing was written") from None
        sim_s = time.perf_counter() - t0
        results = run_benchmark(ds, config, progress=progress, checkpoints=folder, resume=resume)
        results.sections["simulation_s"] = sim_s
        results.wall_s += sim_s
        return results

    results = _benchmark(args, folder, run)
    return _finish(results, args, folder, explicit)


def _world_for(preset: str):
    """The synthetic world of ``run``: the default one; under ``quick`` its test-size variant
    with sessions long enough for the 0.8 / 0.1 / 0.1 time split (30 s)."""
    from dataclasses import replace

    from evaluation.synthetic import WorldConfig

    if preset == "quick":
        return replace(WorldConfig().quick(), task_duration_s=30.0)
    return WorldConfig()


def _add_run_options(p: argparse.ArgumentParser, out_default: str) -> None:
    p.add_argument("--out", type=Path, default=Path(out_default), help=f"report folder (default {out_default})")
    p.add_argument(
        "--preset", choices=["quick", "standard", "paper"], default=None,
        help="training budget: quick (< 1 min), standard (default, < 5 min), paper (Table 1, slow)",
    )
    p.add_argument("--seed", type=int, default=None, help="seed of every random choice (default 0)")
    p.add_argument("--lookahead", help="comma-separated lookaheads m in frames (default 1,2,3,5,10)")
    p.add_argument("--models", help="comma-separated model names (Name or Name/stream; default all)")
    p.add_argument("--delay-ms", help="round-trip delays for the delay analysis (default: recorded ones)")
    p.add_argument("--device", choices=["cpu", "cuda"], default=None, help="device of the networks (default cpu)")
    p.add_argument(
        "--config", type=Path, metavar="FILE.toml",
        help="a configuration file ([run], [world] tables; options given here override it)",
    )
    p.add_argument(
        "--checkpoints", type=Path, metavar="DIR",
        help="keep the networks' training state here (default: OUT.training, removed once the report is written)",
    )
    p.add_argument(
        "--resume", action="store_true",
        help="continue an interrupted run from its training state (same command and options)",
    )
    p.add_argument("--force", action="store_true", help="replace a non-empty --out")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Predict the object angle psi ahead in glove-driven teleoperation of an"
        " Allegro hand; compare the paper's networks with Kalman/IMM filters.",
    )
    p.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    info = sub.add_parser("info", help="validate a dataset folder or session file and summarise it")
    info.add_argument("dataset", type=Path, help="dataset folder (with dataset.json) or a .npz/.csv session")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.set_defaults(func=_cmd_info)

    fk = sub.add_parser("fk", help="fingertip positions of the Allegro hand for one joint vector")
    fk.add_argument(
        "--q", help="16 comma-separated joint angles in rad (joint_0.0 … joint_15.0); default zeros"
    )
    fk.add_argument("--side", choices=["right", "left"], default="right")
    fk.set_defaults(func=_cmd_fk)

    sim = sub.add_parser(
        "simulate",
        help="write the synthetic teleoperation dataset (3 objects x 4 sessions x 60 s and mapping"
        " sessions)",
        description="Simulate the synthetic world (operator, glove, delayed link, Allegro hand,"
        " object, camera with ArUco markers) and write it as a dataset folder.",
    )
    sim.add_argument("out", type=Path, help="dataset folder to create")
    sim.add_argument(
        "--quick", action="store_true", help="the test size (2 x 8 s per object, a 480x360 camera)"
    )
    sim.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    sim.add_argument(
        "--video", action="store_true", help="also write each task session's frames to OUT/videos/"
    )
    sim.add_argument(
        "--video-codec", choices=["mjpg", "ffv1"], default="mjpg",
        help="mjpg (small, lossy; default) or ffv1 (lossless, ~10x larger)",
    )
    sim.add_argument("--workers", type=int, help="worker processes (default: the cores available)")
    sim.add_argument(
        "--figures", type=Path, metavar="DIR", help="also draw the README figures into DIR"
    )
    sim.add_argument(
        "--config", type=Path, metavar="FILE.toml", help="a configuration file; its [world] table sets the world"
    )
    sim.add_argument("--force", action="store_true", help="replace OUT if it exists")
    sim.set_defaults(func=_cmd_simulate)

    ev = sub.add_parser(
        "extract-video",
        help="psi per frame of a video with ArUco markers, as a session CSV",
        description="Measure the object angle in every frame of a video from its ArUco marker(s)"
        " and write a session CSV (t, psi, psi_vis).",
    )
    ev.add_argument("video", type=Path, help="a video OpenCV reads (mp4, avi, ...)")
    ev.add_argument("--out", type=Path, required=True, help="session CSV to write")
    ev.add_argument(
        "--dictionary", default="DICT_4X4_50", help="OpenCV ArUco dictionary (default DICT_4X4_50)"
    )
    ev.add_argument(
        "--object-id", type=int, default=1, help="id of the marker on the object (default 1)"
    )
    ev.add_argument(
        "--reference-id", type=int, default=None,
        help="id of the reference marker on the hand (default: none, angle to the image x axis)",
    )
    ev.add_argument(
        "--calibration", type=Path,
        help="OpenCV YAML/XML file with camera_matrix and distortion_coefficients",
    )
    ev.add_argument(
        "--smooth", type=int, default=5,
        help="frames of the centred moving average that makes psi (odd; default 5, 1 = none)",
    )
    ev.add_argument(
        "--object", default="unknown", help="object name written into the session (default unknown)"
    )
    ev.add_argument("--force", action="store_true", help="replace --out if it exists")
    ev.set_defaults(func=_cmd_extract_video)

    evl = sub.add_parser(
        "evaluate",
        help="fit, score and time every model on a dataset; write the report",
        description="Every model on the same data and splits: MSE/MAE, intervals, model confidence"
        " set, timing, delay analysis; an HTML/Markdown/JSON/CSV report.",
    )
    evl.add_argument("dataset", type=Path, help="dataset folder or a single .npz/.csv session")
    evl.add_argument(
        "--test", type=Path, help="a second dataset: all of it is test data, the first is train/val"
    )
    _add_run_options(evl, "report")
    evl.set_defaults(func=_cmd_evaluate)

    run = sub.add_parser(
        "run",
        help="the main job: simulate the default dataset, evaluate every model, write the report",
    )
    _add_run_options(run, "report")
    run.set_defaults(func=_cmd_run)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (0 ok, 2 user error, 130 interrupted)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt as exc:  # the message says what was not finished, when known
        print(f"{PROG}: {exc or 'interrupted'}", file=sys.stderr)
        return 130
    except (CLIError, DatasetError, FileExistsError, FileNotFoundError, ValueError) as exc:
        if args.debug:
            raise
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
