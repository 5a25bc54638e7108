"""The ``teleop-intent`` command line (also ``python -m evaluation``).

Every user error (a bad file, field or option, an unreachable ``--scheduler``) ends with exit
code 2 and one line on stderr that names it; a task that could not be finished on a cluster
(its workers kept dying) with exit code 1 and a line naming the task; ``--debug`` shows the
traceback instead. Subcommands import their modules only
when run, so ``teleop-intent --help`` is fast.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from evaluation.dataset import DatasetError
from evaluation.presets import PRESET_NAMES

__all__ = ["CLIError", "build_parser", "main"]

PROG = "teleop-intent"


class CLIError(Exception):
    """A user error found by the command line itself (bad option value, refused output)."""


# -- info --------------------------------------------------------------------------------------
def _is_dataset_or_session(path: Path) -> bool:
    """Whether ``info`` reads ``path`` as a dataset (folder with dataset.json, or a session file):
    also when nothing is there, so the error is the dataset's."""
    from evaluation.dataset import SESSION_READERS

    if not path.exists():
        return True
    if path.is_dir():
        return (path / "dataset.json").exists()
    return path.suffix.lower() in SESSION_READERS


def _wants_progress(args: argparse.Namespace) -> bool:
    """Whether a command shows progress: not with ``--quiet``, and only when stderr is a terminal.

    The bars (``models.progress``) keep silent off a terminal by themselves; asking first spares
    a command in a log or a pipe the import of ``models`` (and with it torch) for a bar never
    drawn.
    """
    return not args.quiet and sys.stderr.isatty()


@contextlib.contextmanager
def _reading_bar(args: argparse.Namespace) -> Iterator[Callable[[str], None] | None]:
    """The progress callback of the importers (``evaluation.ingest``): each line it is given
    becomes the text of a bar, wiped when the block ends; None where no progress is shown."""
    if not _wants_progress(args):
        yield None
        return
    from models.progress import progress_bar

    with progress_bar(None, "reading") as bar:
        yield bar.set_description_str


def _cmd_info_recording(args: argparse.Namespace) -> int:
    import warnings

    from evaluation.ingest import IngestWarning, describe_recording

    with warnings.catch_warnings(record=True) as caught, _reading_bar(args) as progress:
        warnings.simplefilter("always", IngestWarning)
        d = describe_recording(args.dataset, progress=progress)
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        start = d["start"]
        unit = "topics" if "bag" in d["format"] else "streams"
        print(
            f"{d['format']} {Path(d['source']).name}: {len(d['streams'])} {unit},"
            f" {d['messages']} messages over {d['duration']:.3f} s"
            + (f" (from t = {start:.9g} s)" if start is not None else "")
        )
        head = ["name", "type", "count", "rate_hz", "start_s", "span_s"]
        table = [head]
        for r in d["streams"]:
            rel = None if r["start"] is None or start is None else r["start"] - start
            span = None if r["start"] is None else r["end"] - r["start"]
            table.append([
                r["name"], r["type"].replace("/msg/", "/"), str(r["count"]),
                "-" if r["rate_hz"] is None else f"{r['rate_hz']:.5g}",
                "-" if rel is None else f"{rel:.3f}", "-" if span is None else f"{span:.3f}",
            ])  # fmt: skip
        widths = [max(len(row[i]) for row in table) for i in range(len(head))]
        for row in table:
            print(("  ".join(c.ljust(w) for c, w in zip(row, widths))).rstrip())
        for r in d["streams"]:
            if r.get("columns"):
                what = "joints" if "JointState" in r["type"] else "columns"
                print(f"{r['name']} {what} ({len(r['columns'])}): {', '.join(r['columns'])}")
            if r.get("problem"):
                print(f"note: {r['problem']}", file=sys.stderr)
    for w in caught:
        print(f"{PROG}: warning: {w.message}", file=sys.stderr)
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    import numpy as np

    from evaluation.dataset import load_dataset

    if not _is_dataset_or_session(args.dataset):
        return _cmd_info_recording(args)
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

    from evaluation.synthetic import Scenario, VideoCodec, WorldConfig, simulate_dataset

    if args.workers is not None and args.workers < 1:
        raise CLIError(f"--workers: must be >= 1, got {args.workers}")
    video = VideoCodec(args.video_codec) if args.video else False
    t0 = time.perf_counter()
    file = _config_file(args)
    scenario = Scenario(args.scenario)
    if file is not None and file.world is not None:
        if scenario is not Scenario.DEFAULT:
            raise CLIError(
                f"--scenario {scenario.value} and the [world] table of {args.config} both set the"
                " world: give one of them"
            )
        world = file.world
    else:
        world = WorldConfig.scenario(scenario)
    ds = simulate_dataset(
        world,
        seed=args.seed,
        out=args.out,
        quick=args.quick,
        workers=args.workers,
        video=video,
        overwrite=args.force,
        progress=_wants_progress(args),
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
    out = Path(args.out)
    if out.suffix.lower() != ".csv":
        raise CLIError(f"--out: {out} must be a .csv file (a session CSV)")
    if out.exists() and not args.force:
        raise CLIError(f"--out: {out} exists; pass --force to replace it")
    if args.smooth < 1 or args.smooth % 2 == 0:
        raise CLIError(f"--smooth: must be an odd number of frames >= 1, got {args.smooth}")
    from dataclasses import replace

    from evaluation.ingest import SOURCE_BY_NAME, ImportOptions, IngestWarning

    opts = ImportOptions(
        object=args.object,
        name=out.stem,
        smooth=args.smooth,
        dictionary=args.dictionary,
        object_id=args.object_id,
        reference_id=args.reference_id,
        calibration=args.calibration,
    )
    import warnings

    with warnings.catch_warnings(record=True) as caught:  # said below in one line, not as a Python warning
        warnings.simplefilter("always", IngestWarning)
        session = SOURCE_BY_NAME["video"].read(args.video, opts, None)
    for w in caught:
        if issubclass(w.category, IngestWarning):
            print(f"note: {w.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    r = session.meta["import"]["video"]
    session = replace(session, meta={})  # the CSV says where it came from in its comments
    has_ref = args.reference_id is not None
    relative = f"relative to marker {args.reference_id}" if has_ref else "to the image x axis"
    undistorted = f"; corners undistorted with {args.calibration}" if args.calibration else ""
    missing = 1.0 - r["detected_fraction"]
    comments = [
        f"teleop-intent extract-video {Path(args.video).name}",
        f"video: {args.video} ({r['frames']} frames, {r['fps']:g} fps); dictionary {args.dictionary};"
        f" object marker {args.object_id}, {relative}{undistorted}",
        "psi_vis: angle of the object marker's top edge (corners 0 -> 1), rad, counter-clockwise"
        f" as seen; NaN where a marker was not found ({missing:.1%} of frames);"
        f" ids seen {r['ids_seen']}",
        f"psi: psi_vis smoothed by a centred moving average of {args.smooth} frames within each"
        " run of detected frames (this recording has no other reference); NaN where psi_vis is"
        " NaN: never interpolated across a gap",
    ]
    session.to_csv(out, comments=comments)
    ref_frames = r["reference_frames"] if has_ref else "-"
    print(
        f"wrote {out}: {r['frames']} frames, psi_vis found in {r['detected_fraction']:.1%}"
        f" (object marker in {r['object_frames']}, reference in {ref_frames})"
    )
    if missing > 0.5:
        print(f"note: psi_vis is missing in {missing:.0%} of the frames", file=sys.stderr)
    return 0


# -- import ------------------------------------------------------------------------------------
def _cmd_import(args: argparse.Namespace) -> int:
    import warnings

    import numpy as np

    from evaluation.dataset import DatasetWarning
    from evaluation.ingest import ImportOptions, IngestWarning, import_recording

    out = Path(args.out)
    if out.suffix.lower() not in (".npz", ".csv"):
        raise CLIError(f"--out: {out} must be a .npz (or .csv) session file")
    if out.exists() and not args.force:
        raise CLIError(f"--out: {out} exists; pass --force to replace it")
    joints = None
    if args.robot_joints is not None:
        joints = tuple(n.strip() for n in args.robot_joints.split(","))
        if len(joints) != 16 or "" in joints:
            raise CLIError(
                f"--robot-joints: needs 16 comma-separated names (of joint_0.0 … joint_15.0, in that order),"
                f" got {len([j for j in joints if j])}"
            )
    opts = ImportOptions(
        robot=args.robot, glove=args.glove, psi=args.psi, image=args.image, robot_joints=joints,
        psi_axis=args.psi_axis, object=args.object, name=out.stem, time=args.time, fps=args.fps,
        clock=args.clock, max_gap_ms=args.max_gap_ms, smooth=args.smooth, dictionary=args.dictionary,
        object_id=args.object_id, reference_id=args.reference_id, calibration=args.calibration,
    )  # fmt: skip
    # the warnings are said below, one line each, once it worked
    with warnings.catch_warnings(record=True) as caught, _reading_bar(args) as progress:
        warnings.simplefilter("always", IngestWarning)
        warnings.simplefilter("always", DatasetWarning)
        session = import_recording(args.source, opts, progress=progress)
    if out.suffix.lower() == ".csv":
        session.to_csv(out, comments=[f"{PROG} import {Path(args.source).name}"])
    else:
        session.to_npz(out)
    imp = session.meta.get("import", {})
    arrays = [f"q_arh ({session.q_arh.shape[1]} joints)"] if session.q_arh is not None else []
    if session.q_dhg is not None:
        arrays.append(f"q_dhg ({session.q_dhg.shape[1]} channels)")
    if session.psi_vis is not None:
        arrays.append(f"psi_vis (found in {np.mean(np.isfinite(session.psi_vis)):.1%})")
    print(
        f"wrote {out}: {len(session)} frames, {session.duration:.3f} s on the clock"
        f" {session.meta.get('clock', '-')}; {', '.join(arrays + ['psi'])}"
    )
    streams = imp.get("streams", {})
    if streams:
        head = ["stream", "role", "type", "messages", "reordered", "duplicates", "record_time", "nan_frames"]
        table = [head] + [
            [name, f["role"], f["type"].replace("/msg/", "/"), *(str(f[k]) for k in head[3:])]
            for name, f in streams.items()
        ]
        widths = [max(len(row[i]) for row in table) for i in range(len(head))]
        for row in table:
            print(("  " + "  ".join(c.ljust(w) for c, w in zip(row, widths))).rstrip())
    for w in caught:
        print(f"{PROG}: warning: {w.message}", file=sys.stderr)
    if session.meta.get("kind") == "mapping":
        print(
            "note: no --psi and no --image: psi is all NaN; written as a mapping session (kind mapping:"
            " glove and robot joints, no reference angle)",
            file=sys.stderr,
        )
    return 0


# -- resample ----------------------------------------------------------------------------------
def _cmd_resample(args: argparse.Namespace) -> int:
    import math

    import numpy as np

    from evaluation._io import refuse_non_empty
    from evaluation.dataset import load_dataset, load_session, save_dataset
    from evaluation.resample import resample_dataset, resample_session

    fps = args.fps
    if not (math.isfinite(fps) and fps > 0):
        raise CLIError(f"--fps: must be a positive number of frames per second, got {fps:g}")
    src, out = args.input, args.out
    if src.is_dir():
        if out.suffix.lower() in (".npz", ".csv"):
            raise CLIError(f"--out: {src} is a dataset folder, so OUT is a dataset folder too, not a {out.suffix} file")
        try:
            refuse_non_empty(out, args.force, "pass --force to replace it")
        except FileExistsError as exc:
            raise CLIError(f"--out: {exc}") from None
        ds = load_dataset(src)
        new = resample_dataset(ds, fps)
        save_dataset(new, out, overwrite=args.force)
        pairs = list(zip(ds.sessions, new.sessions))
        what = f"{len(pairs)} sessions of dataset {ds.name!r} (declared {ds.fps:.5g} fps)"
    elif src.is_file():
        suffix = src.suffix.lower()
        if suffix not in (".npz", ".csv"):
            raise CLIError(f"{src}: expected a dataset folder or a .npz/.csv session file, not {suffix or 'no suffix'}")
        if out.suffix.lower() != suffix:
            raise CLIError(f"--out: {out} must be a {suffix} file, the same kind as {src.name}")
        if out.exists() and not args.force:
            raise CLIError(f"--out: {out} exists; pass --force to replace it")
        s = load_session(src)
        r = resample_session(s, fps)
        if suffix == ".csv":
            line = (
                f"teleop-intent resample {src.name} --fps {fps:g}: from {s.fps:.5g} fps ({len(s)} frames) to"
                f" {fps:g} fps ({len(r)} frames); psi, psi_vis linearly interpolated, NaN in gaps of the old"
                " clock; joints held there"
            )
            r.to_csv(out, comments=[*s.meta.get("comments", []), line])
        else:
            r.to_npz(out)
        pairs = [(s, r)]
        what = f"session {s.name!r}"
    else:
        raise CLIError(f"{src}: no such dataset folder or session file")
    before = sum(len(a) for a, _ in pairs)
    after = sum(len(b) for _, b in pairs)
    in_gaps = sum(int(b.meta["resampled_gap_frames"]) for _, b in pairs)
    print(
        f"wrote {out}: {what} resampled to {fps:g} fps, {before} -> {after} frames;"
        f" {in_gaps} new frames fall in gaps of the old clock (NaN psi and psi_vis there, joints held)"
    )
    head = ["session", "fps_before", "frames_before", "frames_after", "in_gaps", "psi_nan_before", "psi_nan_after"]
    rows = [
        [a.name, f"{a.fps:.5g}", str(len(a)), str(len(b)), str(b.meta["resampled_gap_frames"]),
         str(int(np.isnan(a.psi).sum())), str(int(np.isnan(b.psi).sum()))]
        for a, b in pairs
    ]  # fmt: skip
    table = [head, *rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(head))]
    for row in table:
        print(("  " + "  ".join(c.ljust(w) for c, w in zip(row, widths))).rstrip())
    slower = [a.fps for a, _ in pairs if 0 < a.fps < fps * 0.99]
    if slower:
        ahead = 1000.0 / min(slower)
        print(
            f"note: upsampled from {min(slower):.5g} fps: an interpolated frame holds part of the next original"
            f" frame (up to {ahead:.1f} ms ahead), so lookaheads under {ahead:.1f} ms partly see their target",
            file=sys.stderr,
        )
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
    for name in ("rtt_time_column", "rtt_column", "rtt_model", "rtt_share", "rtt_align", "error_threshold_deg"):
        if getattr(args, name, None) is not None:
            kw[name] = getattr(args, name)
    if getattr(args, "rtt_trace", None) is not None:
        kw["rtt_trace"] = str(args.rtt_trace)
    if kw.get("rtt_trace") is not None and kw.get("rtt_model") is not None:
        raise CLIError("--rtt-trace and --rtt-model: give one of them (a measured trace or a model)")
    if getattr(args, "split", None) is not None:
        kw["split"] = args.split
    if getattr(args, "folds", None) is not None:
        kw["folds"] = args.folds
    if getattr(args, "fit_objective", None) is not None:
        kw["fit_objective"] = args.fit_objective
    elif getattr(args, "objective_default", None) is not None:  # the command's own default
        kw.setdefault("fit_objective", args.objective_default)
    if kw.get("preset") == "quick":  # smaller statistics for the first look, unless the file sets them
        kw.setdefault("bootstrap_reps", 200)
        kw.setdefault("timing_steps", 500)
    return RunConfig(**kw)


def _differs(old: dict, new: dict) -> str:
    """The top-level keys in which two ``--resume`` stamps differ, comma-separated."""
    return ", ".join(sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k)))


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
            raise CLIError(
                f"--resume: {folder} is the state of another run (differs in {_differs(old, fingerprint)});"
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

    from evaluation.executor import TaskFailed
    from evaluation.runner import RunInterrupted

    try:
        results = run(folder, args.resume)
    except TaskFailed as exc:  # the trainings that finished are kept, as after Ctrl-C
        raise TaskFailed(
            f"{exc}. Not written: the report. The finished trainings are in {folder}: run the same"
            " command with --resume to continue"
        ) from None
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


def _executor(args: argparse.Namespace):
    """The executor of ``--workers`` / ``--scheduler`` (serial without either); a context
    manager that shuts down the cluster it started, also on errors and Ctrl-C."""
    from evaluation.executor import ClusterUnreachable, make_executor

    workers = getattr(args, "workers", None)
    if workers is not None and workers < 1:
        raise CLIError(f"--workers: needs an integer >= 1, got {workers}")
    try:
        return make_executor(workers, getattr(args, "scheduler", None))
    except ClusterUnreachable as exc:
        raise CLIError(f"--scheduler: {exc}") from None
    except ImportError as exc:  # pragma: no cover - dask is a dependency
        raise CLIError(f"--workers/--scheduler need dask[distributed] ({exc})") from None


def _check_out(out: Path, force: bool) -> None:
    from evaluation._io import refuse_non_empty

    try:
        refuse_non_empty(out, force, "pass --force to replace it")
    except FileExistsError as exc:
        raise CLIError(f"--out: {exc}") from None


def _show(results, out: Path, quiet: bool) -> None:
    print(f"report: {out / 'index.html'}  (also report.md, results.json, results.csv, figures/)")
    print(f"split: {results.dataset.get('split_reason') or results.dataset['split']}")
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
    mapping = results.sections.get("mapping") if results.dataset.get("mapping_only") else None
    if mapping:
        n = max(mapping["n"].values(), default=0)
        base = mapping.get("baseline")
        skill = {k: v for k, v in (mapping.get("skill") or {}).items() if v is not None and k != base}
        said = [f"{k} {v:.4f} rad" + (f" (skill {skill[k]:.2f})" if k in skill else "")
                for k, v in mapping["rmse"].items()]  # fmt: skip
        glove = f"glove ({mapping['channels']} channels) -> Allegro"
        print(f"mapping, {glove}, RMSE on {n} held-out pairs: {', '.join(said)}")
    from evaluation.report import executor_line

    print(f"wall time {results.wall_s:.1f} s; fitted on {executor_line(results.sections.get('executor'))}")
    for name, n in (results.sections.get("executor", {}).get("retried") or {}).items():  # said even with --quiet
        print(f"note: task {name} was restarted {n} time(s) after its worker died; its results are those of an"
              " undisturbed fit", file=sys.stderr)  # fmt: skip
    by_reason: dict[str, list[str]] = {}
    for sk in results.skipped:  # said even with --quiet: a model missing from the tables is news
        who = sk["model"] if sk["stream"] == "-" else f"{sk['model']}/{sk['stream']}"
        by_reason.setdefault(sk["reason"], []).append(who)
    for reason, who in by_reason.items():
        more = f" and {len(who) - 6} more" if len(who) > 6 else ""
        print(f"note: skipped {', '.join(who[:6])}{more}: {reason}", file=sys.stderr)
    for w in results.warnings:  # said even with --quiet: a number that means little is news
        print(f"warning [{w['code']}] {w['subject']}: {w['message']}", file=sys.stderr)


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
    if getattr(args, "export", None) is not None:
        if results.dataset.get("mapping_only"):
            print(f"note: --export: nothing written to {args.export}: the dataset has no session with a"
                  " reference psi, so no psi predictor was fitted", file=sys.stderr)
        else:
            _export(results, args.export, args.force)
    return 0


def _export(results, folder: Path, force: bool) -> None:
    """``--export DIR``: every fitted model of the final fit, and DIR/manifest.json."""
    from evaluation.deploy import export_predictors

    _check_out(folder, force)
    manifest = export_predictors(results.fitted, folder, _export_info(results), overwrite=force)
    print(f"exported {len(manifest['models'])} models to {folder} (manifest.json names each)")


def _export_info(results) -> dict:
    """What the manifest says of each exported model beside its file: frame rate, test MSE."""
    mse = {
        (f"{r['model']}/{r['stream']}", r["lookahead"]): r["mse"] for r in results.rows if r["object"] == "all"
    }
    return {
        "fps": results.dataset["fps"],
        "dataset": results.dataset["name"],
        "split": results.dataset["split"],
        "mse": mse,
    }


def _delay_source(config):
    """The run's per-frame delays (``--rtt-trace`` / ``--rtt-model``), read and said before anything
    runs; None without either. A trace that cannot be used is a one-line error naming its row."""
    from evaluation.delay import TraceError
    from evaluation.delay_eval import load_delay_source

    try:
        src = load_delay_source(config)
    except TraceError as exc:
        raise CLIError(f"--rtt-trace: {exc}") from None
    except OSError as exc:
        raise CLIError(f"--rtt-trace: cannot read {config.rtt_trace}: {exc.strerror or exc}") from None
    if src is None:
        return None
    d = src.describe()
    if src.kind == "trace":
        print(f"RTT trace {src.file}: {src.source.summary()}")
        print(f"  fitted: {d['fitted']}" if d["fitted"] else "  fitted: (no model: the trace has no spread to fit)")
    else:
        print(f"RTT model: {d['model']}")
    q = src.quantiles_ms()
    share = "the round trip" if src.share == 1.0 else f"{src.share:g} x the RTT"
    print(f"  delay per frame: {share}, aligned by {src.align}; p50 {q['p50']:.1f} ms, p90 {q['p90']:.1f},"
          f" p95 {q['p95']:.1f}, p99 {q['p99']:.1f} ms")  # fmt: skip
    return src


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from evaluation.dataset import load_dataset
    from evaluation.runner import run_benchmark

    config = _run_config(args, _config_file(args))
    _check_out(args.out, args.force)
    if args.export is not None:  # before the run, not after minutes of fitting
        _check_out(args.export, args.force)
    src = _delay_source(config)
    ds = load_dataset(args.dataset)
    test = load_dataset(args.test) if args.test is not None else None
    progress = _wants_progress(args)
    fp = _fingerprint(
        "evaluate", config, dataset=str(args.dataset.resolve()), test=None if test is None else str(args.test.resolve())
    )

    with _executor(args) as ex:  # a cluster that cannot be reached is said before anything is written
        folder, explicit = _training_folder(args, fp)

        def run(folder: Path, resume: bool):
            return run_benchmark(
                ds, config, test_dataset=test, progress=progress, checkpoints=folder, resume=resume, executor=ex,
                delay_source=src,
            )  # fmt: skip

        results = _benchmark(args, folder, run)
    return _finish(results, args, folder, explicit)


def _cmd_run(args: argparse.Namespace) -> int:
    import time

    from evaluation.runner import run_benchmark
    from evaluation.synthetic import config_to_dict, simulate_dataset

    file = _config_file(args)
    config = _run_config(args, file)
    if config.preset == "quick" and args.split is None and "split" not in (file.run if file else {}):
        # the quick world's sessions are cut in time: rolling origin would refit every model
        # five times and take the first look past its minute
        from dataclasses import replace

        config = replace(config, split="time")
    _check_out(args.out, args.force)
    if args.export is not None:  # before the run, not after minutes of fitting
        _check_out(args.export, args.force)
    src = _delay_source(config)
    progress = _wants_progress(args)
    world = file.world if file is not None and file.world is not None else _world_for(config.preset)
    fp = _fingerprint("run", config, world=json.loads(json.dumps(config_to_dict(world))))
    ex = _executor(args)  # a cluster that cannot be reached is said before anything is written
    try:
        folder, explicit = _training_folder(args, fp)  # checked before the minute of simulation
    except BaseException:
        ex.close()
        raise

    def run(folder: Path, resume: bool):
        t0 = time.perf_counter()
        if progress:
            print(f"simulating the synthetic dataset ({world.name}) ...", file=sys.stderr)
        try:
            ds = simulate_dataset(world, seed=config.seed, progress=progress)
        except KeyboardInterrupt:
            raise KeyboardInterrupt("interrupted while simulating the dataset; nothing was written") from None
        sim_s = time.perf_counter() - t0
        results = run_benchmark(
            ds, config, progress=progress, checkpoints=folder, resume=resume, executor=ex, delay_source=src
        )
        results.sections["simulation_s"] = sim_s
        results.wall_s += sim_s
        return results

    with ex:
        results = _benchmark(args, folder, run)
    return _finish(results, args, folder, explicit)


def _seed_list(text: str, option: str) -> tuple[int, ...]:
    """``0,1,2``, ``0-4`` or both (``0-2,7``): integers >= 0, in order, without repeats."""
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        lo, dash, hi = part.partition("-")
        try:
            vals = range(int(lo), int(hi) + 1) if dash else [int(part)]
        except ValueError:
            raise CLIError(f"{option}: {part!r} is not an integer or a range A-B") from None
        if dash and int(hi) < int(lo):
            raise CLIError(f"{option}: the range {part!r} is empty")
        out += [v for v in vals if v not in out]
    if not out or any(v < 0 for v in out):
        raise CLIError(f"{option}: needs integers >= 0 (e.g. 0,1,2 or 0-4), got {text!r}")
    return tuple(out)


def _cmd_sweep(args: argparse.Namespace) -> int:
    import shutil
    from dataclasses import asdict, replace

    from evaluation.sweep import SweepMember, run_sweep

    seeds = _seed_list(args.seeds, "--seeds")
    presets = tuple(dict.fromkeys(p.strip() for p in args.presets.split(",") if p.strip()))
    bad = [p for p in presets if p not in PRESET_NAMES]
    if not presets or bad:
        raise CLIError(f"--presets: needs one or more of {', '.join(PRESET_NAMES)}, got {args.presets!r}")
    if args.datasets and args.world_seeds:
        raise CLIError("--world-seeds: only without --datasets (it chooses the simulated worlds)")
    file = _config_file(args)
    configs = {}
    for preset in presets:
        args.preset, args.seed = preset, None
        args.objective_default = "forecast" if args.datasets else "likelihood"  # as evaluate / run
        config = _run_config(args, file)
        if not args.datasets and preset == "quick" and args.split is None and "split" not in (file.run if file else {}):
            config = replace(config, split="time")  # as `run --preset quick`: the quick world is cut in time
        configs[preset] = config
    plan_datasets: dict[str, str] = {}
    if args.datasets:
        paths = [Path(p.strip()) for p in args.datasets.split(",") if p.strip()]
        for path in paths:
            label = path.stem or "dataset"
            while label in plan_datasets:
                label += "'"
            plan_datasets[label] = str(path.resolve())
    else:
        world_seeds = _seed_list(args.world_seeds or "0", "--world-seeds")
        for ws in world_seeds:
            plan_datasets[f"world{ws}"] = f"simulated: the synthetic world of the preset, world seed {ws}"
    members = [SweepMember(ds, p, s) for ds in plan_datasets for p in presets for s in seeds]
    plan = {
        "command": "sweep",
        "members": [m.label for m in members],
        "datasets": plan_datasets,
        "configs": {p: json.loads(json.dumps(asdict(c), default=str)) for p, c in configs.items()},
    }
    stamp = args.out / "sweep-plan.json"
    if args.resume:
        try:
            old = json.loads(stamp.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError, UnicodeDecodeError):
            raise CLIError(f"--resume: {args.out} holds no sweep to continue (no readable sweep-plan.json)") from None
        if old != plan:
            raise CLIError(
                f"--resume: {args.out} is another sweep (differs in {_differs(old, plan)}); use the same options,"
                " or drop --resume to start afresh"
            )
    else:
        _check_out(args.out, args.force)
    with _executor(args) as ex:  # a cluster that cannot be reached is said before anything is written
        if not args.resume and args.out.exists():
            shutil.rmtree(args.out)
        say = (lambda msg: None) if args.quiet else (lambda msg: print(f"sweep: {msg}", file=sys.stderr))
        datasets: dict = {}
        if args.datasets:
            from evaluation.dataset import load_dataset

            for label, path in plan_datasets.items():
                datasets[label] = load_dataset(Path(path))
        else:
            from evaluation.synthetic import simulate_dataset

            for label in plan_datasets:
                for preset in presets:
                    world = file.world if file is not None and file.world is not None else _world_for(preset)
                    say(f"simulating {label} ({world.name}) for {preset}")
                    datasets[(label, preset)] = simulate_dataset(
                        world, seed=int(label[len("world"):]), progress=_wants_progress(args)
                    )
        args.out.mkdir(parents=True, exist_ok=True)
        stamp.write_text(json.dumps(plan, indent=1) + "\n", encoding="utf-8")
        progress = None if args.quiet else say
        results = run_sweep(
            members, datasets, configs, args.out, executor=ex, resume=args.resume, progress=progress,
            task_progress=sys.stderr.isatty(), sources=plan_datasets,
        )  # fmt: skip
    print(f"sweep report: {args.out / 'index.html'}  (also report.md, sweep.json, sweep.csv, results.csv,"
          " figures/, members/)")  # fmt: skip
    from evaluation.sweep import leader_lines

    for line in leader_lines(results):
        print(f"  {line}")
    print(f"{len(members)} runs in {results.wall_s:.1f} s on {results.executor['kind']}"
          f" ({results.executor['workers']} worker(s))")  # fmt: skip
    return 0


def _world_for(preset: str):
    """The synthetic world of ``run``: the default one; under ``quick`` its test-size variant
    with sessions long enough for the 0.8 / 0.1 / 0.1 time split (30 s)."""
    from dataclasses import replace

    from evaluation.synthetic import WorldConfig

    if preset == "quick":
        return replace(WorldConfig().quick(), task_duration_s=30.0)
    return WorldConfig()


def _add_run_options(p: argparse.ArgumentParser, out_default: str, sweep: bool = False) -> None:
    p.add_argument("--out", type=Path, default=Path(out_default), help=f"report folder (default {out_default})")
    if not sweep:
        p.add_argument(
            "--preset", choices=PRESET_NAMES, default=None,
            help="training budget: quick (< 1 min), standard (default, < 5 min), paper (Table 1, slow)",
        )
        p.add_argument("--seed", type=int, default=None, help="seed of every random choice (default 0)")
    p.add_argument("--lookahead", help="comma-separated lookaheads m in frames (default 1,2,3,5,10)")
    p.add_argument("--models", help="comma-separated model names (Name or Name/stream; default all)")
    p.add_argument("--delay-ms", help="round-trip delays for the delay analysis (default: recorded ones)")
    g = p.add_argument_group(
        "time-varying delay",
        "score every model also at the delay each test frame meets on a real link (docs/delay.md)",
    )
    g.add_argument(
        "--rtt-trace", type=Path, metavar="FILE",
        help="a measured RTT trace: a CSV/whitespace table with a time and an RTT column (ms unless"
        " the name says), a JSON list or one column of RTTs, or Linux ping output",
    )
    g.add_argument("--rtt-time-column", metavar="NAME", help="the trace's time column (default: found by name)")
    g.add_argument("--rtt-column", metavar="NAME", help="the trace's RTT column (default: found by name)")
    g.add_argument(
        "--rtt-model", metavar="SPEC",
        help="a delay model instead of a trace, e.g. lognormal:shift=40,median=80,sigma=0.3,p_spike=0.02,"
        "spike_median=400,burst=0.7 (the line a trace's fit prints)",
    )
    g.add_argument(
        "--rtt-share", type=float, metavar="S",
        help="part of the RTT the prediction must cover, in (0, 1] (default 1: the round trip, as --delay-ms"
        " counts it; 0.5: one way)",
    )
    g.add_argument(
        "--rtt-align", choices=["cycle", "wallclock"], default=None,
        help="cycle (default: the trace from a seeded random offset per test session, repeated) or"
        " wallclock (by absolute time; the trace and the sessions' start_time must have it)",
    )
    g.add_argument(
        "--error-threshold-deg", type=float, metavar="DEG",
        help="report the share of frames whose error exceeds this, per delay bin (default 5)",
    )
    p.add_argument("--device", choices=["cpu", "cuda"], default=None, help="device of the networks (default cpu)")
    p.add_argument(
        "--split", choices=["auto", "time", "session", "cv"], default=None,
        help="time (0.8/0.1/0.1 in each session), session (whole sessions), cv (rolling origin over"
        " --folds folds) or auto (default: time where its test part holds >= 1000 scorable samples, else cv)",
    )
    p.add_argument("--folds", type=int, default=None, help="folds K of --split cv (default 5)")
    p.add_argument(
        "--fit-objective", choices=["likelihood", "forecast"], default=None,
        help="what the filters' parameters are chosen by: forecast (the m-step forecast error, a fit per"
        " lookahead; evaluate's default) or likelihood (the one-step innovations, one fit; run's default,"
        " which keeps the demo within its budget)",
    )
    if not sweep:
        p.add_argument(
            "--export", type=Path, metavar="DIR",
            help="also write every fitted model of the final fit to DIR (with DIR/manifest.json), for `predict`",
        )
    p.add_argument(
        "--config", type=Path, metavar="FILE.toml",
        help="a configuration file ([run], [world] tables; options given here override it)",
    )
    if not sweep:
        p.add_argument(
            "--checkpoints", type=Path, metavar="DIR",
            help="keep the networks' training state here (default: OUT.training, removed once the report is written)",
        )
    p.add_argument(
        "--resume", action="store_true",
        help="sweep: skip the members already finished in OUT, continue the interrupted ones" if sweep
        else "continue an interrupted run from its training state (same command and options)",
    )
    _add_executor_options(p)
    p.add_argument("--force", action="store_true", help="replace a non-empty --out")
    p.add_argument("--quiet", action="store_true", help="no progress lines or bars")


def _add_executor_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--workers", type=int, metavar="N",
        help="fit on a local Dask cluster of N single-threaded worker processes (default: serially, in"
        " this process); the results are the same",
    )
    p.add_argument(
        "--scheduler", metavar="ADDRESS",
        help="fit on an existing Dask cluster, given its scheduler's address (tcp://host:8786; default:"
        " $DASK_SCHEDULER_ADDRESS); every worker must see the same paths as this machine",
    )


# -- predict -----------------------------------------------------------------------------------
def _time_range(session, start: float | None, stop: float | None):
    """The frames of ``session`` with start <= t <= stop (``--start``/``--stop``)."""
    import numpy as np

    if start is None and stop is None:
        return session
    lo = -np.inf if start is None else start
    hi = np.inf if stop is None else stop
    idx = np.flatnonzero((session.t >= lo) & (session.t <= hi))
    if idx.size == 0:
        raise CLIError(
            f"--start/--stop: no frame of session {session.name!r} lies in [{lo:g}, {hi:g}] s"
            f" (it runs from {session.t[0]:g} to {session.t[-1]:g} s)"
        )
    return session.slice(int(idx[0]), int(idx[-1]) + 1)


def _cmd_predict(args: argparse.Namespace) -> int:
    import warnings

    import numpy as np

    from evaluation.dataset import DatasetWarning, load_dataset, load_session
    from evaluation.deploy import find_exported, is_export, predict_session, write_predictions

    out = args.out
    if out.suffix.lower() != ".csv":
        raise CLIError(f"--out: {out} must be a .csv file")
    if out.exists() and not args.force:
        raise CLIError(f"--out: {out} exists; pass --force to replace it")
    if args.lookahead is not None and args.lookahead < 0:
        raise CLIError(f"--lookahead: must be a number of frames >= 0, got {args.lookahead}")
    streams = None
    if args.streams is not None:
        streams = tuple(s.strip() for s in args.streams.split(",") if s.strip())
        if not streams:
            raise CLIError(f"--streams: {args.streams!r} names no stream (e.g. vis, or vis,kin)")
    with warnings.catch_warnings(record=True) as caught:  # said below, one line each
        warnings.simplefilter("always")
        # psi_<stream> arrays are the streams a session carries for predict: not news here
        warnings.filterwarnings("ignore", r".*unknown key\(s\) \['psi_\w+'(, 'psi_\w+')*\] kept", DatasetWarning)
        if is_export(args.model_path):
            target = find_exported(args.model_path, args.model, args.lookahead)
        elif args.model is not None or args.lookahead is not None:
            raise CLIError(
                f"--model/--lookahead pick a model from an export folder's manifest.json; {args.model_path}"
                " is not an export folder"
            )
        else:
            target = args.model_path
        if args.session.is_dir():
            ds = load_dataset(args.session)
            names = [s.name for s in ds.sessions]
            if args.session_name is not None:
                if args.session_name not in names:
                    raise CLIError(
                        f"--session: no session {args.session_name!r} in {args.session}; it has {', '.join(names)}"
                    )
                session = ds[args.session_name]
            elif len(names) == 1:
                session = ds.sessions[0]
            else:
                raise CLIError(f"--session: {args.session} holds {len(names)} sessions; name one of {', '.join(names)}")
        else:
            if args.session_name is not None:
                raise CLIError(f"--session: names a session of a dataset folder; {args.session} is a session file")
            session = load_session(args.session)
        session = _time_range(session, args.start, args.stop)
        pred = predict_session(target, session, streams)
    for w in caught:
        print(f"{PROG}: warning: {w.message}", file=sys.stderr)
    write_predictions(
        out, pred.t, pred.psi_hat, pred.variance if pred.has_variance else None,
        model=pred.model, lookahead=pred.lookahead, fps=pred.fps,
    )  # fmt: skip
    ahead = f" ({1000 * pred.lookahead / pred.fps:.0f} ms)" if pred.fps else ""
    missing = int(np.isnan(pred.psi_hat).sum())
    print(
        f"wrote {out}: {len(pred.t)} frames of session {pred.session!r}; {pred.model} ({pred.cls}) on"
        f" {','.join(pred.streams)}, {pred.lookahead} frames ahead{ahead}"
        + (", with its variance" if pred.has_variance else "")
        + (f"; {missing} frames without a forecast" if missing else "")
    )
    return 0


def _add_marker_options(p: argparse.ArgumentParser) -> None:
    """The ArUco options of every command that measures psi_vis from frames (extract-video, import)."""
    p.add_argument("--dictionary", default="DICT_4X4_50", help="OpenCV ArUco dictionary (default DICT_4X4_50)")
    p.add_argument("--object-id", type=int, default=1, help="id of the marker on the object (default 1)")
    p.add_argument(
        "--reference-id", type=int, default=None,
        help="id of the reference marker on the hand (default: none, angle to the image x axis)",
    )  # fmt: skip
    p.add_argument(
        "--calibration", type=Path, help="OpenCV YAML/XML file with camera_matrix and distortion_coefficients"
    )
    p.add_argument(
        "--smooth", type=int, default=5,
        help="frames of the centred moving average that makes psi from psi_vis (odd; default 5, 1 = none)",
    )  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Predict the object angle psi ahead in glove-driven teleoperation of an"
        " Allegro hand; compare the paper's networks with Kalman/IMM filters.",
    )
    p.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    info = sub.add_parser(
        "info", help="validate a dataset folder or session file and summarise it; or list a bag's topics"
    )
    info.add_argument(
        "dataset",
        type=Path,
        metavar="PATH",
        help="dataset folder (with dataset.json), a .npz/.csv session, a ROS 1/2 bag or a folder of CSV logs",
    )
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.add_argument("--quiet", action="store_true", help="no progress bar while a recording is read")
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
        " object, camera with ArUco markers) and write it as a dataset folder. --scenario"
        " stress writes the world on which the classical filters fall apart: 60 fps; 15 % of"
        " frames with a gross marker error of 3-10 deg (heavy-tailed psi_vis); glare hiding"
        " the object marker in bursts (a two-state Markov chain: 10 % of frames, bursts of"
        " 0.2 s mean, at most 0.5 s); quick moves that mostly stop dead (a smooth speed-up,"
        " then an abrupt stop at the goal) and holds; a stiff robot and contacts, so that the"
        " object stops with the hand. The dataset is named after the scenario (stress,"
        " stress-quick); every setting is in evaluation/synthetic/config.py.",
    )
    sim.add_argument("out", type=Path, help="dataset folder to create")
    sim.add_argument(
        "--quick", action="store_true", help="the test size (2 x 8 s per object, a 480x360 camera)"
    )
    sim.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    sim.add_argument(
        "--scenario", choices=["default", "stress"], default="default",
        help="the named world: default (the paper's setting, 30 fps) or stress (60 fps, gross"
        " marker errors, bursty dropouts, moves that stop dead); --quick applies to either",
    )
    sim.add_argument(
        "--video", action="store_true", help="also write each task session's frames to OUT/videos/"
    )
    sim.add_argument(
        "--video-codec", choices=["mjpg", "ffv1"], default="mjpg",
        help="mjpg (small, lossy; default) or ffv1 (lossless, ~10x larger)",
    )
    sim.add_argument("--workers", type=int, help="worker processes (default: the cores available)")
    sim.add_argument(
        "--figures", type=Path, metavar="DIR", help="also draw the figures of docs/synthetic-world.md into DIR"
    )
    sim.add_argument(
        "--config", type=Path, metavar="FILE.toml", help="a configuration file; its [world] table sets the world"
    )
    sim.add_argument("--force", action="store_true", help="replace OUT if it exists")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.set_defaults(func=_cmd_simulate)

    ev = sub.add_parser(
        "extract-video",
        help="psi per frame of a video with ArUco markers, as a session CSV",
        description="Measure the object angle in every frame of a video from its ArUco marker(s)"
        " and write a session CSV (t, psi, psi_vis).",
    )
    ev.add_argument("video", type=Path, help="a video OpenCV reads (mp4, avi, ...)")
    ev.add_argument("--out", type=Path, required=True, help="session CSV to write")
    _add_marker_options(ev)
    ev.add_argument(
        "--object", default="unknown", help="object name written into the session (default unknown)"
    )
    ev.add_argument("--force", action="store_true", help="replace --out if it exists")
    ev.set_defaults(func=_cmd_extract_video)

    imp = sub.add_parser(
        "import",
        help="a ROS 1/2 bag or a folder of per-stream CSV logs onto one frame clock, as a session",
        description="Read the named streams of a ROS 1 bag, a ROS 2 bag (folder, .db3, .mcap) or a"
        " folder of CSV logs (one per stream, each with its own t column) and put them on one frame"
        " clock: the image topic's stamps, else a grid at --fps. Streams are linearly interpolated;"
        " a frame further than --max-gap-ms from a stream's nearest message is NaN for it; nothing is"
        " extrapolated. Run `info SOURCE` first to see the topics.",
    )
    imp.add_argument("source", type=Path, metavar="BAG|FOLDER", help="a .bag, a ROS 2 bag, or a folder of CSV logs")
    imp.add_argument("--out", type=Path, required=True, help="session file to write (.npz, or .csv)")
    imp.add_argument("--robot", metavar="TOPIC", help="Allegro joint states (sensor_msgs/JointState) -> q_arh")
    imp.add_argument(
        "--robot-joints",
        metavar="NAME,...",
        help="the robot's 16 joint names in the order joint_0.0 … joint_15.0 (default: those names)",
    )
    imp.add_argument("--glove", metavar="TOPIC", help="glove readings (JointState or Float64/32MultiArray) -> q_dhg")
    imp.add_argument(
        "--image",
        metavar="TOPIC",
        help="camera (sensor_msgs/Image or CompressedImage) -> psi_vis; its stamps are the clock",
    )
    imp.add_argument(
        "--psi", metavar="TOPIC", help="reference angle (std_msgs/Float64, or a pose/quaternion/transform) -> psi"
    )
    imp.add_argument("--psi-axis", choices=["x", "y", "z"], default="z", help="the axis whose twist is psi (default z)")
    imp.add_argument("--object", default="unknown", help="object name written into the session (default unknown)")
    imp.add_argument(
        "--time",
        choices=["header", "record"],
        default="header",
        help="stamps: header (default; record time where a message has none or it is zero) or record time",
    )
    imp.add_argument("--fps", type=float, help="rate of the grid clock, Hz (needed without --image or --clock)")
    imp.add_argument("--clock", metavar="STREAM", help="take this topic's (or log file's) stamps as the clock")
    imp.add_argument(
        "--max-gap-ms",
        type=float,
        help="a frame further than this from a stream's nearest message is NaN (default: 2 clock periods)",
    )
    _add_marker_options(imp)
    imp.add_argument("--force", action="store_true", help="replace --out if it exists")
    imp.add_argument("--quiet", action="store_true", help="no progress bar")
    imp.set_defaults(func=_cmd_import)

    rs = sub.add_parser(
        "resample",
        help="put a dataset or a session on a new uniform frame clock",
        description="Resample every session onto t[0] + k/F up to its last frame (nothing extrapolated):"
        " psi and psi_vis linearly interpolated and NaN inside gaps of the old clock (two frames more"
        " than 1.5 median periods apart); glove and Allegro joints interpolated, held inside gaps.",
    )
    rs.add_argument("input", type=Path, metavar="DATASET|SESSION", help="dataset folder or a .npz/.csv session")
    rs.add_argument("--fps", type=float, required=True, help="the new frame rate, Hz")
    rs.add_argument(
        "--out", type=Path, required=True,
        help="dataset folder to write (for a DATASET) or a session file of the same kind (for a SESSION)",
    )
    rs.add_argument("--force", action="store_true", help="replace --out if it exists")
    rs.set_defaults(func=_cmd_resample)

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
    evl.set_defaults(func=_cmd_evaluate, objective_default="forecast")

    run = sub.add_parser(
        "run",
        help="the main job: simulate the default dataset, evaluate every model, write the report",
    )
    _add_run_options(run, "report")
    run.set_defaults(func=_cmd_run, objective_default="likelihood")

    sw = sub.add_parser(
        "sweep",
        help="the same benchmark over several seeds (datasets, presets): the seed-to-seed spread",
        description="One run per seed x dataset x preset, each with its own report under OUT/members/,"
        " and a report of each model's MSE over the seeds (mean, standard deviation, how often in the"
        " confidence set, how often it led). On the simulated world without --datasets.",
    )
    sw.add_argument("--seeds", default="0-4", help="the runs' seeds: 0,1,2 or 0-4 (default 0-4)")
    sw.add_argument("--presets", "--preset", default="standard", help="comma-separated presets (default standard)")
    sw.add_argument(
        "--datasets", metavar="A,B", help="comma-separated dataset folders or sessions (default: the simulated world)"
    )
    sw.add_argument(
        "--world-seeds", metavar="S", help="without --datasets: the simulated worlds' seeds, as --seeds (default 0)"
    )
    _add_run_options(sw, "sweep-report", sweep=True)
    sw.set_defaults(func=_cmd_sweep)

    pr = sub.add_parser(
        "predict",
        help="apply a saved (e.g. --export-ed) predictor to a session; write its forecasts as CSV",
        description="psi m frames ahead (and its variance, where the model gives one) at every frame of"
        " a session, by a saved predictor: a filter's .json, a network's checkpoint, a composite's"
        " folder, or one model of an export folder (--model). The vis stream is the session's psi_vis;"
        " kin and fk must be in the session's .npz as arrays psi_kin / psi_fk.",
    )
    pr.add_argument("model_path", type=Path, metavar="MODEL_PATH", help="a saved predictor, or an export folder")
    pr.add_argument("session", type=Path, metavar="SESSION", help="a .npz/.csv session, or a dataset folder")
    pr.add_argument("--out", type=Path, required=True, help="CSV to write (t, psi_hat[, psi_hat_var])")
    pr.add_argument("--model", metavar="NAME/stream", help="the model of an export folder (e.g. KalmanCV/vis)")
    pr.add_argument(
        "--lookahead", type=int, metavar="M", help="its lookahead, where the export holds it at several"
    )
    pr.add_argument(
        "--session", dest="session_name", metavar="NAME", help="the session of a dataset folder"
    )
    pr.add_argument(
        "--streams", metavar="S[,S]",
        help="the session streams the model reads, in order (vis, kin, fk), for a model saved by itself",
    )
    pr.add_argument(
        "--start", type=float, metavar="T0",
        help="predict only the frames from time T0 (s) on; the model starts afresh there (default: the first frame)",
    )
    pr.add_argument(
        "--stop", type=float, metavar="T1", help="... up to time T1 (s) inclusive (default: the last frame)"
    )
    pr.add_argument("--force", action="store_true", help="replace --out if it exists")
    pr.set_defaults(func=_cmd_predict)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (0 ok, 1 a task that could not be finished,
    2 user error, 130 interrupted)."""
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
    except Exception as exc:
        from evaluation.executor import TaskFailed

        if not isinstance(exc, TaskFailed) or args.debug:
            raise
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
