"""One frame clock for a multi-rate recording: the rules by which ``teleop-intent import`` puts
every stream of a bag or a folder of logs onto the frames of one session.

A recording holds streams that arrive at their own rates and with their own jitter (joint states
at ~300 Hz, a glove at ~100 Hz, a camera at 30 fps, a reference angle at whatever rate); a session
(docs/architecture.md, "Dataset format") holds one row per frame. The rules, in the order they apply:

1. **Stamps.** A message is placed at its header stamp (``--time header``, the default), or at
   the time the recorder wrote it where it has no header or its stamp is zero (said in a warning
   with the count); ``--time record`` takes record time for every message. A log file's stamps
   are its ``t`` column (s).
2. **Order.** Stamps out of order are sorted (stably); messages with exactly the same stamp are
   merged, the last one read kept. Both are counted and said in one ``IngestWarning`` per
   stream. A stream whose own stamps (header stamps, a log's ``t``) go *backwards* by more than
   one clock period, i.e. some stamp lies more than a period before one read earlier, is an
   error: that is a restarted clock or two recordings in one, not jitter.
3. **The clock.** The frames are the image stream's stamps when there is one (after rule 2);
   else the stamps of the stream ``--clock`` names; else a regular grid at ``--fps F`` from the
   first to the last message of the first stream given (in the order robot, glove, ψ):
   t_k = t_first + k / F for k = 0, 1, … while t_k ≤ t_last. A clock of fewer than 2 frames is
   an error. The clock period Δ is the median step between frames. The session's ``t`` is
   t_k − t_0 (it starts at 0); ``meta["start_time"]`` keeps t_0 as absolute time (s), and for a
   bag ``meta["start_time_ns"]`` the same in integer nanoseconds. Stamps are taken relative to
   the recording's first stamp (in integer ns for a bag) before they become float seconds, so
   no precision is lost to the size of Unix time.
4. **Values.** A stream is linearly interpolated at each frame between the two messages that
   bracket it, (1 − w) x_i + w x_{i+1} with w = (t − t_i) / (t_{i+1} − t_i); a frame exactly on a
   message takes that message's value. Angles (ψ from a topic or a log) are unwrapped over the
   messages first, so an interpolation never crosses a 2π jump. The image stream is the clock, so
   ψ_vis is its frames' values as measured, never interpolated.
5. **Gaps.** A frame further than the maximum gap (``--max-gap-ms``, default 2 Δ) from the
   *nearest* message of a stream is NaN for that stream: a whole row of NaN for ``q_arh`` /
   ``q_dhg`` (a dropout frame), NaN for ψ. Nothing is extrapolated: frames before a stream's first
   message or after its last are NaN for it, however close.
6. **Bad values.** A message holding a value that is not finite is left out (counted, warned).
7. **What ψ is.** ψ is the ``--psi`` stream when there is one; else ψ_vis smoothed (a centred
   moving average of ``--smooth`` frames within each run of detected frames, as
   ``extract-video``) when there are images; else all NaN: a mapping session (``kind`` =
   ``mapping``), which is said on the command line.

The work is vectorised: one ``np.searchsorted`` per stream finds every frame's bracket.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from numpy.typing import NDArray

from evaluation.dataset import Session
from evaluation.ingest._common import ImportOptions, IngestError, IngestWarning, Recording, Role, Stream

__all__ = ["Prepared", "align", "grid_clock", "interpolate", "prepare"]

#: A grid frame within this many seconds past the last message still counts as on it (absorbs
#: the rounding of t_first + k / F).
_GRID_TOLERANCE_S = 1e-9


class Prepared:
    """A stream after rule 2: sorted, duplicate stamps merged.

    Attributes
    ----------
    t : ndarray, shape (M,)
        Strictly increasing stamps, s.
    values : ndarray, shape (M, C)
    reordered : int
        Messages whose stamp was earlier than one read before them.
    duplicates : int
        Messages dropped because a later one had the same stamp.
    backwards_s : float
        The largest step backwards of the stamps as read, s (0 when in order).
    backwards_at : int
        The message (in read order) where it happens.
    """

    def __init__(self, stream: Stream) -> None:
        t = stream.t
        if t.size == 0:
            raise IngestError(f"{stream.name}: no messages to import")
        ahead = np.maximum.accumulate(t)  # latest stamp read so far, (M,)
        back = ahead - t  # how far each stamp lies before it, s
        k = int(np.argmax(back))
        self.backwards_s = float(back[k])
        self.backwards_at = k
        self.reordered = int(np.count_nonzero(back > 0))
        order = np.argsort(t, kind="stable")  # equal stamps keep the order read
        ts, vs = t[order], stream.values[order]
        keep = np.r_[ts[1:] != ts[:-1], True]  # the last of each run of equal stamps
        self.duplicates = int(ts.size - np.count_nonzero(keep))
        self.t = ts[keep]
        self.values = vs[keep]
        self.stream = stream


def prepare(stream: Stream) -> Prepared:
    """Rule 2 for one stream, with its ``IngestWarning``; see ``Prepared``."""
    p = Prepared(stream)
    said = []
    if p.reordered:
        said.append(f"{p.reordered} message(s) out of order (sorted by stamp)")
    if p.duplicates:
        said.append(f"{p.duplicates} duplicate stamp(s) (merged, the last message kept)")
    if said:
        warnings.warn(f"{stream.name}: {'; '.join(said)}", IngestWarning, stacklevel=3)
    return p


def check_backwards(p: Prepared, period: float) -> None:
    """IngestError if the stream's own stamps go backwards by more than ``period`` (rule 2)."""
    if p.stream.header and p.backwards_s > period:
        raise IngestError(
            f"{p.stream.name}: its stamps go backwards by {p.backwards_s * 1000:.1f} ms at message"
            f" {p.backwards_at}, more than a clock period ({period * 1000:.1f} ms): a restarted clock?"
            " Import the parts separately, or use record time (--time record)"
        )


def grid_clock(first: float, last: float, fps: float) -> NDArray[np.float64]:
    """first + k / fps for k = 0, 1, … while ≤ last (rule 3), shape (K,)."""
    count = int(math.floor((last - first + _GRID_TOLERANCE_S) * fps)) + 1
    return first + np.arange(max(count, 0)) / fps


def interpolate(
    t: NDArray[np.float64], values: NDArray[np.float64], frames: NDArray[np.float64], max_gap: float
) -> NDArray[np.float64]:
    """A prepared stream's values at the frames (rules 4 and 5).

    Parameters
    ----------
    t : ndarray, shape (M,)
        Strictly increasing stamps, s.
    values : ndarray, shape (M, C)
        Finite values.
    frames : ndarray, shape (K,)
        The clock, s.
    max_gap : float
        A frame further than this (s) from the nearest message is NaN.

    Returns
    -------
    ndarray, shape (K, C)
        Rows of NaN outside [t[0], t[−1]] and more than ``max_gap`` from the nearest message.
    """
    m = t.size
    if m == 1:
        out = np.where((frames == t[0])[:, None], values[0][None, :], np.nan)
        return out.astype(np.float64)
    right = np.clip(np.searchsorted(t, frames, side="right"), 1, m - 1)  # t[right-1] <= f < t[right]
    left = right - 1
    span = t[right] - t[left]  # (K,) > 0: stamps are strictly increasing
    w = np.clip((frames - t[left]) / span, 0.0, 1.0)[:, None]  # (K, 1) weight of the right message
    # (1 - w) x_i + w x_{i+1}; exactly x_i on a message (w = 0), x_{i+1} at the last (w = 1)
    out = (1.0 - w) * values[left] + w * values[right]  # (K, C)
    nearest = np.minimum(np.abs(frames - t[left]), np.abs(t[right] - frames))  # (K,) s
    missing = (frames < t[0]) | (frames > t[-1]) | (nearest > max_gap)
    out[missing] = np.nan
    return out


def _unwrap(a: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.unwrap(a, axis=0)


def align(rec: Recording, opts: ImportOptions) -> Session:
    """The recording's streams on one frame clock, as a session (the module's rules).

    Parameters
    ----------
    rec : Recording
        Streams as read; ``Role.IMAGE`` carries ψ_vis per frame (rad, NaN where undetected).
    opts : ImportOptions

    Returns
    -------
    Session
        ``t`` from 0; ``q_arh``, ``q_dhg``, ``psi``, ``psi_vis`` as the streams give; ``meta``:
        ``source``, ``start_time``, ``clock``, ``robot_joints``, ``glove_joints``, ``kind`` and
        ``import`` (per stream: type, messages, reordered, duplicates, record-time stamps,
        dropped, NaN frames).

    Raises
    ------
    IngestError
        No stream at all, a grid clock without ``fps``, a clock of fewer than 2 frames, stamps
        going backwards by more than a clock period.
    """
    streams = rec.streams
    if not streams:
        raise IngestError(f"{rec.path}: nothing to import: name at least one stream (--robot, --glove, --psi, --image)")
    prepared = {role: prepare(s) for role, s in streams.items()}
    image = prepared.get(Role.IMAGE)
    # -- rule 3: the clock
    if image is not None:
        clock_p = image
        what = f"image {image.stream.name}"
    elif rec.clock is not None:
        clock_p = next((p for p in prepared.values() if p.stream is rec.clock), None) or prepare(rec.clock)
        what = f"stamps of {rec.clock.name}"
    else:
        clock_p = None
    if clock_p is not None:
        frames = clock_p.t
        if frames.size >= 2:
            check_backwards(clock_p, float(np.median(np.diff(frames))))
    else:
        first = next(prepared[r] for r in (Role.ROBOT, Role.GLOVE, Role.PSI) if r in prepared)
        if opts.fps is None:
            raise IngestError(
                f"{rec.path}: there is no image stream to be the frame clock: give its rate with --fps F"
                f" (a grid from the first to the last message of {first.stream.name}), or --clock STREAM"
            )
        frames = grid_clock(first.t[0], first.t[-1], opts.fps)
        what = f"grid {opts.fps:g} Hz from {first.stream.name}"
    if frames.size < 2:
        raise IngestError(
            f"{rec.path}: the frame clock ({what}) has {frames.size} frame(s); a session needs at least 2"
        )
    period = float(np.median(np.diff(frames)))  # Δ, s
    max_gap = 2.0 * period if opts.max_gap_ms is None else opts.max_gap_ms / 1000.0
    for p in prepared.values():
        check_backwards(p, period)
    t0 = float(frames[0])
    # -- rules 4 and 5
    out: dict[Role, NDArray[np.float64]] = {}
    report: dict[str, dict] = {}
    for role, p in prepared.items():
        if role is Role.IMAGE:
            v = p.values[:, 0]  # one value per frame: the clock is this stream
            nan_frames = int(np.count_nonzero(np.isnan(v)))
        else:
            values = _unwrap(p.values) if role is Role.PSI else p.values
            v = interpolate(p.t, values, frames, max_gap)
            nan_frames = int(np.count_nonzero(np.isnan(v[:, 0])))
            if role is Role.PSI:
                v = v[:, 0]
        out[role] = v
        s = p.stream
        report[s.name] = {
            "role": role.value,
            "type": s.msgtype,
            "messages": int(s.t.size),
            "reordered": p.reordered,
            "duplicates": p.duplicates,
            "record_time": s.record_time,
            "dropped": s.dropped,
            "nan_frames": nan_frames,
            **s.facts,
        }
    # -- rule 7: psi
    psi_vis = out.get(Role.IMAGE)
    if Role.PSI in out:
        psi, kind = out[Role.PSI], "task"
    elif psi_vis is not None:
        from estimators.vision import smooth_runs

        psi, kind = smooth_runs(psi_vis, opts.smooth), "task"
    else:
        psi, kind = np.full(frames.size, np.nan), "mapping"
    meta = {
        "source": rec.path.name,
        "start_time": rec.epoch + t0,
        "clock": what,
        "kind": kind,
        "import": {"streams": report, "frames": int(frames.size), "max_gap_ms": max_gap * 1000.0},
    }
    if rec.epoch_ns is not None:  # exact, where float seconds of Unix time keep only ~0.2 µs
        meta["start_time_ns"] = rec.epoch_ns + round(t0 * 1e9)
    if Role.ROBOT in streams:
        meta["robot_joints"] = list(streams[Role.ROBOT].columns)
    if Role.GLOVE in streams:
        meta["glove_joints"] = list(streams[Role.GLOVE].columns)
    return Session(
        t=frames - t0,
        psi=psi,
        q_dhg=out.get(Role.GLOVE),
        q_arh=out.get(Role.ROBOT),
        psi_vis=psi_vis,
        object=opts.object,
        name=opts.name or rec.path.stem or rec.path.name,
        meta=meta,
    )
