"""Time-varying link delay: RTT traces, a parametric RTT model, and the delay at each frame (issue 17).

Today's evaluation scores every model at fixed lookaheads m = ⌈D·fps⌉ for fixed delays D. A
cellular link does not keep one delay: its round trip time (RTT) wanders and spikes (handovers,
retransmissions). This module supplies the delay D_n each frame n of a session meets, from a
measured trace or a model fitted to one; ``evaluation.scoring.delayed_targets`` turns it into the
targets ψ(t_n + D_n).

Three parts, each usable alone:

* :func:`read_rtt_trace` reads a measured trace into an :class:`RTTTrace`: a table (CSV or
  whitespace-separated) with a time column and an RTT column, a bare RTT sample (a JSON list or
  a one-column file), or raw Linux ``ping`` output. Everything read is checked; a violation is a
  :class:`TraceError` naming the file and the line.
* :class:`RTTModel` is a shifted log-normal body with a spike tail (a generalised Pareto excess
  over a threshold), optionally correlated in time (spikes in bursts, values through a Gaussian
  AR(1) latent); it is fitted to a trace (:meth:`RTTModel.fit`) or written as a string
  (:meth:`RTTModel.from_string`, for a ``--rtt-model`` option).
* :func:`delays_for_session` gives D (N,) in s at a session's frame times, by cycling the trace
  from a seeded random offset or by matching wall-clock time.

Semantics of a trace between measurements: a zero-order hold. The RTT at time τ is that of the
latest sample at or before τ — the delay a packet meets is known only when the next measurement
comes, and holding the last one is what a controller that measures its link would assume. Equal
time stamps are allowed (integer-millisecond logs have them); the later sample in file order is
then the latest.

The model, in full (units: ms; Φ the standard normal CDF)::

    body  (state 0):  rtt = shift + exp(mu + sigma·Z), conditioned on rtt ≤ u;  mu = ln(median − shift)
    spike (state 1):  rtt = u + Y,  Y ~ GPD(scale, shape) conditioned on u + Y ≤ max
    state:  a Markov chain, P(1 → 1) = burst, P(0 → 1) = p·(1 − burst)/(1 − p): a share p in state 1
    value:  the state's quantile function at Φ(g_k),  g_k = rho·g_{k−1} + √(1 − rho²)·e_k

so a share p of values lies above the threshold u (the fit's split is the model's), and with
p = 0 the series is exactly an AR(1) of ln(rtt − shift). The state is a chain of its own
(Gilbert–Elliott) because spikes on a cellular link come in bursts — a handover or an outage
lasts several samples: in the public 5G and LTE traces we tried (CICV 5G, NUWiNS Maine, IMC'23
"on wheels") a spike was followed by another 45–84 % of the time, where independent spikes
would give their share (0.5–6 %) and spikes as the top of one AR(1) latent (a Gaussian copula)
gave 1.5–39 %, its extremes being asymptotically independent. The one latent g keeps the
magnitudes correlated within a state and across a change. The spike excess is a generalised
Pareto distribution because the excesses of almost any distribution over a high threshold tend
to one (Pickands 1975; Balkema & de Haan 1974): it covers a bounded tail (shape < 0, as a 5G
trace whose spikes stop at 700 ms), an exponential one (0) and a power law (> 0) with one
parameter, where a log-normal spike fitted to the same traces put the spikes' median up to 60 %
off and a pure Pareto (Hill) tail their 99th percentile up to 40 times too high.
"""

from __future__ import annotations

import csv
import datetime as _dt
import enum
import json
import math
import os
import re
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal, special, stats

__all__ = [
    "MAX_HOLD_STEPS",
    "MAX_RTT_MS",
    "MAX_TRACE_BYTES",
    "RTT_NAMES",
    "TIME_NAMES",
    "Alignment",
    "RTTModel",
    "RTTTrace",
    "TraceError",
    "TraceKind",
    "TraceSummary",
    "delays_for_session",
    "read_rtt_trace",
]

#: The largest RTT accepted (ms). A minute is beyond any working round trip: a larger value is a
#: unit mistake (µs read as ms) or a broken log, and it would make the lookahead absurd.
MAX_RTT_MS = 60_000.0
#: Larger trace files are refused unread (a day of pings at 5 Hz is about 30 MB of text).
MAX_TRACE_BYTES = 256 * 1024 * 1024
#: A step between two measurements longer than this many median steps is a gap (a trace made
#: of several runs): cycling joins the runs end to end instead of holding one value across it,
#: and wall-clock alignment refuses a frame that falls in it.
MAX_HOLD_STEPS = 10.0
#: A frame within this time (s) after a sample's stamp is at that sample: far below any
#: measurement's resolution, above the rounding of a Unix time plus a frame time (about 2e-7 s).
_HOLD_EPS_S = 1e-6
#: Column names recognised as the time column, most preferred first, after the unit is taken off
#: (``time_s`` → ``time``, ``pub_time(ms)`` → ``pub_time``): the time a packet was sent, so that
#: a logger's send stamp (``pub_time``) wins over its receive stamp.
TIME_NAMES = (
    "t", "time", "timestamp", "ts", "t_unix", "unix_time", "time_unix", "epoch", "unix",
    "pub_time", "send_time", "sent_time", "tx_time", "time_sent", "t_send", "t_sent",
)  # fmt: skip
#: Column names recognised as the RTT column (in ms unless the name carries another unit).
RTT_NAMES = ("rtt", "round_trip_time", "round_trip", "roundtrip", "delay", "latency", "ping")

#: Seconds per unit, for units written in column names (``rtt_ms``, ``delay(ms)``, ``t [s]``).
_UNIT_S = {
    "s": 1.0, "sec": 1.0, "secs": 1.0, "second": 1.0, "seconds": 1.0,
    "ms": 1e-3, "msec": 1e-3, "msecs": 1e-3, "millis": 1e-3, "millisecond": 1e-3, "milliseconds": 1e-3,
    "us": 1e-6, "µs": 1e-6, "usec": 1e-6, "microseconds": 1e-6, "ns": 1e-9, "nanoseconds": 1e-9,
}  # fmt: skip
_NAME_UNIT = re.compile(
    r"^(?P<base>.*?)\s*(?:[(\[]\s*(?P<u1>[^)\]]*?)\s*[)\]]|[_\s](?P<u2>"
    + "|".join(sorted(_UNIT_S, key=len, reverse=True))
    + r"))$",
    re.IGNORECASE,
)
#: Unix time in s lies in [1e9, 1e10) from 2001 to 2286: a time column there is absolute. A time
#: column without a unit in its name whose values reach 1e11 is Unix time in ms (1e11 s would
#: be 3000 years).
_UNIX_S = (1e9, 1e10)
_UNIX_MS_FROM = 1e11

# ``64 bytes from host (1.2.3.4): icmp_seq=3 ttl=56 time=83.5 ms``, with ping -D's ``[epoch]`` or
# a logger's ``[YYYY-MM-DD HH:MM:SS.ffffff]`` before it; icmp_req is the name older iputils used.
_PING_REPLY = re.compile(
    r"^\s*(?:\[(?P<stamp>[^\]]*)\]\s*)?\d+ bytes from (?P<host>.+?): icmp_[rs]eq=(?P<seq>\d+)\b.*?"
    r"\btime[=<]\s*(?P<rtt>[0-9]+(?:\.[0-9]*)?)\s*ms(?P<rest>.*)$"
)
_PING_HEADER = re.compile(r"^\s*(?:\[[^\]]*\]\s*)?PING\s")
_PING_STATS = re.compile(r"(\d+) packets transmitted, (\d+) (?:packets )?received(?:.*?\btime (\d+)\s*ms)?")
_DATE_STAMP = ("%Y-%m-%d %H:%M:%S.%f", "%Y-%m-%d %H:%M:%S")


class TraceError(ValueError):
    """An RTT trace that cannot be used; the message names the file and, where there is one, the row.

    Attributes
    ----------
    file : str
        The trace file (or ``<trace>`` for one built in memory).
    row : int or None
        The 1-based line of the file (the 1-based item of a JSON list; the 0-based index of an
        in-memory trace) at fault, where there is one.
    """

    def __init__(
        self, file: str | os.PathLike[str], row: int | None, message: str, *, where: str | None = None
    ) -> None:
        self.file = str(file)
        self.row = row
        if row is not None and where is None:
            where = f"line {row}"
        super().__init__(f"{self.file}: {where}: {message}" if where else f"{self.file}: {message}")

    def __reduce__(self) -> tuple[Any, ...]:
        # picklable (raised in a worker process, it reaches the caller whole): rebuilt from its
        # message, file and row rather than through __init__, which would format it again
        return (_rebuilt_trace_error, (self.file, self.row, str(self)))


def _rebuilt_trace_error(file: str, row: int | None, text: str) -> TraceError:
    err = TraceError.__new__(TraceError)
    ValueError.__init__(err, text)
    err.file, err.row = file, row
    return err


class TraceKind(enum.Enum):
    """What a trace was read from."""

    TABLE = "table"  # CSV or whitespace-separated columns, or one column of RTTs
    JSON = "json"  # a JSON list of RTTs
    PING = "ping"  # Linux ping output
    MEMORY = "memory"  # built in memory


class Alignment(enum.Enum):
    """How a trace's time is laid over a session's (:func:`delays_for_session`)."""

    CYCLE = "cycle"  # the trace repeated from a seeded random offset
    WALLCLOCK = "wallclock"  # the trace's RTT at each frame's absolute time


# -- the trace -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TraceSummary:
    """Statistics of a trace (:meth:`RTTTrace.summary`); RTTs in ms, times in s.

    Quantiles are numpy's default (linear interpolation between order statistics).
    """

    n: int  # RTT samples
    lost: int  # packets sent without a reply (ping), or empty RTT fields (table, JSON null)
    span_s: float | None  # last time − first time; None without times
    step_s: float | None  # median positive step between samples; None without times
    min_ms: float
    median_ms: float
    p90_ms: float
    p95_ms: float
    p99_ms: float
    max_ms: float
    share_over_2x: float  # share of samples above twice the median
    share_over_5x: float  # share of samples above five times the median

    def as_dict(self) -> dict[str, Any]:
        """The fields as a dictionary (for JSON)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def __str__(self) -> str:
        span = "" if self.span_s is None else f" over {self.span_s:.1f} s (step {1000 * (self.step_s or 0):.0f} ms)"
        return (
            f"{self.n} RTTs{span}, {self.lost} lost; median {self.median_ms:.1f} ms, p90 {self.p90_ms:.1f},"
            f" p95 {self.p95_ms:.1f}, p99 {self.p99_ms:.1f}, max {self.max_ms:.1f} ms;"
            f" {100 * self.share_over_2x:.2f} % over 2× median, {100 * self.share_over_5x:.2f} % over 5×"
        )


@dataclass(frozen=True, eq=False)
class RTTTrace:
    """A measured series of round trip times, validated.

    Parameters
    ----------
    rtt_ms : ndarray, shape (n,)
        Round trip times in ms, finite, in [0, ``MAX_RTT_MS``]; n ≥ 1.
    t : ndarray, shape (n,), or None
        Time of each sample in s, non-decreasing (equal stamps allowed); None for a bare sample
        (the RTTs in order, no clock).
    absolute : bool
        Whether ``t`` is Unix time (s since 1970 UTC), which wall-clock alignment needs.
    source : str
        Where it was read from (for messages).
    lost : int
        Packets without a reply (ping) or samples without an RTT (an empty field, a JSON null).
    kind : TraceKind
        The format it was read from.
    """

    rtt_ms: NDArray[np.float64]
    t: NDArray[np.float64] | None = None
    absolute: bool = False
    source: str = ""
    lost: int = 0
    kind: TraceKind = TraceKind.MEMORY

    def __post_init__(self) -> None:
        src = self.source or "<trace>"
        rtt = np.array(self.rtt_ms, dtype=np.float64)  # a copy: the trace owns its arrays
        if rtt.ndim != 1:
            raise TraceError(src, None, f"rtt_ms must have shape (n,), got {rtt.shape}")
        t = None if self.t is None else np.array(self.t, dtype=np.float64)
        if t is not None and t.shape != rtt.shape:
            raise TraceError(src, None, f"t must have shape {rtt.shape} like rtt_ms, got {t.shape}")
        _check_samples(src, rtt, t, None, self.lost)
        if self.absolute and t is None:
            raise TraceError(src, None, "absolute=True needs time stamps t")
        if isinstance(self.lost, bool) or not isinstance(self.lost, (int, np.integer)) or self.lost < 0:
            raise TraceError(src, None, f"lost must be a count >= 0, got {self.lost!r}")
        rtt.setflags(write=False)
        if t is not None:
            t.setflags(write=False)
        object.__setattr__(self, "rtt_ms", rtt)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "lost", int(self.lost))
        object.__setattr__(self, "kind", TraceKind(self.kind))

    def __len__(self) -> int:
        return int(self.rtt_ms.shape[0])

    def __repr__(self) -> str:
        clock = "no times" if self.t is None else ("Unix time" if self.absolute else "relative time")
        return f"RTTTrace(n={len(self)}, {clock}, lost={self.lost}, kind={self.kind.value}, source={self.source!r})"

    @property
    def step_s(self) -> float | None:
        """Median positive step between samples (s); None without times or without a positive step."""
        if self.t is None:
            return None
        d = np.diff(self.t)
        d = d[d > 0]
        return float(np.median(d)) if d.size else None

    @property
    def span_s(self) -> float | None:
        """t[-1] − t[0] (s); None without times."""
        return None if self.t is None else float(self.t[-1] - self.t[0])

    def summary(self) -> TraceSummary:
        """The trace's statistics: n, lost, span, median step, quantiles, share of spikes."""
        r = self.rtt_ms
        med = float(np.median(r))
        p90, p95, p99 = (float(v) for v in np.percentile(r, [90, 95, 99]))
        return TraceSummary(
            n=len(self),
            lost=self.lost,
            span_s=self.span_s,
            step_s=self.step_s,
            min_ms=float(r.min()),
            median_ms=med,
            p90_ms=p90,
            p95_ms=p95,
            p99_ms=p99,
            max_ms=float(r.max()),
            share_over_2x=float(np.mean(r > 2 * med)),
            share_over_5x=float(np.mean(r > 5 * med)),
        )


def _check_samples(
    src: str,
    rtt: NDArray[np.float64],
    t: NDArray[np.float64] | None,
    rows: NDArray[np.int64] | None,
    lost: int = 0,
    label: str = "line",
) -> None:
    """Raise a TraceError at the first sample that is not a usable RTT or time (file order).

    ``rows`` holds the 1-based file line (``label`` "line") or JSON item ("item") of each
    sample; without it the message names the array index.
    """

    def at(k: int, what: str) -> tuple[int, str]:
        if rows is None:
            return k, f"{what}[{k}]"
        return int(rows[k]), f"{label} {int(rows[k])}"

    if rtt.size == 0:
        raise TraceError(src, None, "holds no RTT sample" + (f" ({lost} lost, none received)" if lost else ""))
    bad = ~np.isfinite(rtt) | (rtt < 0) | (rtt > MAX_RTT_MS)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        v = float(rtt[k])
        if not math.isfinite(v):
            why = f"RTT {v!r} is not a finite number"
        elif v < 0:
            why = f"RTT {v:g} ms is negative"
        else:
            why = (
                f"RTT {v:g} ms is over {MAX_RTT_MS:g} ms, more than any round trip takes"
                " (a column in µs read as ms? name its unit, e.g. rtt_us)"
            )
        row, where = at(k, "rtt_ms")
        raise TraceError(src, row, why, where=where)
    if t is None:
        return
    if not np.all(np.isfinite(t)):
        k = int(np.flatnonzero(~np.isfinite(t))[0])
        row, where = at(k, "t")
        raise TraceError(src, row, f"time {float(t[k])!r} is not a finite number", where=where)
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        k = int(back[0]) + 1
        row, where = at(k, "t")
        prev = at(k - 1, "t")[1]
        raise TraceError(
            src,
            row,
            f"time {float(t[k])!r} s goes back from {float(t[k - 1])!r} s ({prev}): a trace is in time order"
            " (equal stamps are allowed; concatenated or shuffled logs must be sorted first)",
            where=where,
        )


# -- reading ---------------------------------------------------------------------------------------
def read_rtt_trace(
    path: str | os.PathLike[str],
    *,
    time_column: str | None = None,
    rtt_column: str | None = None,
    tz: _dt.tzinfo | None = None,
    interval_s: float | None = None,
) -> RTTTrace:
    """Read and validate an RTT trace: a table, a bare RTT sample, or Linux ``ping`` output.

    The format is recognised from the content:

    * **ping output** — any line ``N bytes from HOST: icmp_seq=K ttl=… time=X ms`` (or a ``PING``
      header). A line may start with ping -D's ``[UNIX_SECONDS]`` (absolute time) or a logger's
      ``[YYYY-MM-DD HH:MM:SS.ffffff]`` (absolute only when ``tz`` says its zone; otherwise the
      time is relative to the first reply). Without stamps the times are ``(icmp_seq − first)·
      interval`` with ``interval_s``, else the interval of the statistics line (its total time
      over transmitted − 1), else there are none. Lost packets are the missing ``icmp_seq``
      numbers (the first is 1, or 0 where a log starts at 0), or the statistics line's
      transmitted − received where that is more (replies still missing at the end); duplicates
      (``DUP!``) are skipped. Several runs (``PING`` headers) in one file are counted each.
    * **JSON** — a list of RTTs in ms (``null``: a lost packet).
    * **a table** — comma-, tab-, semicolon- or whitespace-separated columns with a header, ``#``
      lines being comments. The time and RTT columns are ``time_column`` / ``rtt_column`` where
      given, else the first of :data:`TIME_NAMES` / :data:`RTT_NAMES` found, after any unit is
      taken off the name (``delay(ms)``, ``rtt_ms``, ``time_s``, ``t [s]``). The unit of the name
      applies (s, ms, us, ns); without one the RTT is in ms and the time in s, unless its values
      reach 1e11 (Unix time in ms). A time column is absolute when its name says ``unix`` or
      ``epoch`` or its values (in s) are Unix times (1e9 … 1e10). Without a time column the
      trace has no times. A file of one column (with or without a header) is a bare RTT
      sample; an empty RTT field is a lost packet.

    Parameters
    ----------
    path : path-like
    time_column, rtt_column : str, optional
        Column names of a table (exact, else case-insensitive).
    tz : datetime.tzinfo, optional
        The zone of ``[YYYY-MM-DD HH:MM:SS]`` stamps in ping output; with it their times are
        absolute (Unix time).
    interval_s : float, optional
        The sending interval of ping output without stamps (``ping -i``), s.

    Returns
    -------
    RTTTrace

    Raises
    ------
    TraceError
        Naming the file, and the line where there is one: unreadable, not UTF-8, none of the
        formats, no RTT column, an RTT that is not a number, negative, not finite or over
        ``MAX_RTT_MS``, a time going backwards, no sample.
    """
    path = Path(path)
    src = str(path)
    if interval_s is not None and not (math.isfinite(interval_s) and interval_s > 0):
        raise ValueError(f"interval_s must be a positive number of seconds, got {interval_s!r}")
    try:
        size = path.stat().st_size
        if size > MAX_TRACE_BYTES:
            raise TraceError(src, None, f"{size} bytes is larger than the {MAX_TRACE_BYTES} allowed")
        raw = path.read_bytes()
    except OSError as exc:
        raise TraceError(src, None, f"cannot read the file ({exc.strerror})") from exc
    try:
        text = raw.decode("utf-8-sig")  # a spreadsheet's byte-order mark dropped
    except UnicodeDecodeError as exc:
        raise TraceError(
            src,
            None,
            f"is not UTF-8 text ({exc.reason} at byte {exc.start}): none of the trace formats"
            " (a table, a JSON list, ping output)",
        ) from None
    if "\x00" in text:
        raise TraceError(src, None, "is a binary file: none of the trace formats (a table, a JSON list, ping output)")
    lines = text.splitlines()
    if any(_PING_REPLY.match(ln) or _PING_HEADER.match(ln) for ln in lines):
        if time_column is not None or rtt_column is not None:
            raise TraceError(src, None, "is ping output, which has no columns to name (time_column, rtt_column)")
        return _read_ping(src, lines, tz, interval_s)
    head = text.lstrip()[:1]
    if path.suffix.lower() == ".json" or head in ("[", "{"):
        if time_column is not None or rtt_column is not None:
            raise TraceError(src, None, "is JSON, which has no columns to name (time_column, rtt_column)")
        return _read_json(src, text)
    return _read_table(src, lines, time_column, rtt_column)


def _read_json(src: str, text: str) -> RTTTrace:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TraceError(src, exc.lineno, f"is not JSON ({exc.msg}, column {exc.colno})") from None
    except RecursionError:
        raise TraceError(src, None, "is not a JSON list of numbers (nested too deeply)") from None
    if not isinstance(data, list):
        raise TraceError(src, None, f"is a JSON {type(data).__name__}; a JSON trace is a list of RTTs in ms")
    values: list[float] = []
    items: list[int] = []
    lost = 0
    for k, v in enumerate(data):
        if v is None:
            lost += 1
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            values.append(float(v))
            items.append(k + 1)
        else:
            why = f"{_show(v)} is not an RTT in ms (a number, or null for a lost packet)"
            raise TraceError(src, k + 1, why, where=f"item {k + 1}")
    rtt = np.array(values, dtype=np.float64)
    _check_samples(src, rtt, None, np.asarray(items, dtype=np.int64), lost, label="item")
    return RTTTrace(rtt_ms=rtt, source=src, lost=lost, kind=TraceKind.JSON)


def _split_unit(name: str) -> tuple[str, str | None]:
    """(base, unit) of a column name: ``delay(ms)`` → (``delay``, ``ms``); names lower-cased."""
    s = name.strip().strip("\"'").lower()
    m = _NAME_UNIT.match(s)
    base, unit = (m.group("base"), m.group("u1") or m.group("u2")) if m else (s, None)
    return re.sub(r"[\s\-]+", "_", base.strip()), (unit.strip() if unit else None)


def _find_column(src: str, names: list[str], wanted: str | None, known: tuple[str, ...], what: str) -> int | None:
    """Index of the column named ``wanted``, else of the first of ``known`` present; None if none."""
    if wanted is not None:
        if wanted in names:
            return names.index(wanted)
        low = [n.lower() for n in names]
        if wanted.lower() in low:
            return low.index(wanted.lower())
        raise TraceError(src, None, f"has no column {wanted!r} for the {what} (columns: {', '.join(names)})")
    best: tuple[int, int] | None = None
    for j, n in enumerate(names):
        base, unit = _split_unit(n)
        if base in known and (unit is None or unit in _UNIT_S):
            rank = (known.index(base), j)
            best = rank if best is None or rank < best else best
    return None if best is None else best[1]


def _read_table(src: str, lines: list[str], time_column: str | None, rtt_column: str | None) -> RTTTrace:
    body = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not body:
        raise TraceError(src, None, "holds no RTT sample (the file has no lines but comments)")
    first_line, first = body[0]
    if "," in first:
        rows = list(csv.reader([ln for _, ln in body]))
    elif "\t" in first:
        rows = [ln.split("\t") for _, ln in body]
    elif ";" in first:
        rows = [ln.split(";") for _, ln in body]
    else:
        rows = [ln.split() for _, ln in body]
    line_no = [n for n, _ in body]
    head = [h.strip() for h in rows[0]]
    if all(_number(h) is not None for h in head):  # no header: a bare sample of one column
        if len(head) != 1:
            raise TraceError(
                src,
                first_line,
                f"has {len(head)} columns but no header naming them: a table needs a header"
                f" with a time and an RTT column ({', '.join(TIME_NAMES[:3])}…, {', '.join(RTT_NAMES[:3])}…)",
            )
        if time_column is not None or rtt_column is not None:
            raise TraceError(src, None, "has no header, so no column can be named (time_column, rtt_column)")
        names, data, data_lines = ["rtt"], rows, line_no
    else:
        names, data, data_lines = [h.strip("\"'") for h in head], rows[1:], line_no[1:]
        if "" in names:
            raise TraceError(src, first_line, f"column {names.index('') + 1} of the header has no name")
    if len(names) == 1:  # one column: the RTTs, whatever its name, unless it is a clock
        if _split_unit(names[0])[0] in TIME_NAMES and rtt_column is None:
            raise TraceError(src, None, f"has only a time column ({names[0]!r}) and no RTT column")
        j_rtt, j_t = 0, None
    else:
        j_rtt = _find_column(src, names, rtt_column, RTT_NAMES, "RTT")
        if j_rtt is None:
            raise TraceError(
                src,
                None,
                "is none of the trace formats (no ping reply, not a JSON list) and, as a table, has no RTT"
                f" column: none of {', '.join(names)} is one of {', '.join(RTT_NAMES)} (with a unit such as"
                " _ms or (ms)); name it with rtt_column",
            )
        j_t = _find_column(src, names, time_column, TIME_NAMES, "time")
        if j_t == j_rtt:
            raise TraceError(src, None, f"column {names[j_rtt]!r} cannot be both the time and the RTT")
    # to ms: the name's unit where it has one, else the values are ms already
    rtt_scale = 1.0 if _split_unit(names[j_rtt])[1] is None else _unit_scale(src, names[j_rtt], "RTT") * 1000.0
    if not data:
        raise TraceError(src, None, "has a header but no rows")
    rtt: list[float] = []
    times: list[float] = []
    kept: list[int] = []
    lost = 0
    need = max(j_rtt, -1 if j_t is None else j_t)
    for row, n in zip(data, data_lines):
        if len(row) <= need:
            raise TraceError(src, n, f"has {len(row)} fields, fewer than the {need + 1} the columns need")
        s = row[j_rtt].strip()
        if not s:
            lost += 1  # an empty RTT field: a packet without a reply
            continue
        v = _number(s)
        if v is None:
            raise TraceError(src, n, f"column {names[j_rtt]!r}: {s[:40]!r} is not a number")
        rtt.append(v * rtt_scale)
        kept.append(n)
        if j_t is not None:
            s = row[j_t].strip()
            tv = _number(s)
            if tv is None:
                raise TraceError(src, n, f"column {names[j_t]!r}: {s[:40]!r} is not a time in s or ms")
            times.append(tv)
    r = np.array(rtt, dtype=np.float64)
    t: NDArray[np.float64] | None = None
    absolute = False
    if j_t is not None:
        t = np.array(times, dtype=np.float64)
        base, unit = _split_unit(names[j_t])
        if unit is not None:
            t = t * _unit_scale(src, names[j_t], "time")
        finite = t[np.isfinite(t)]
        if unit is None and finite.size and np.max(np.abs(finite)) >= _UNIX_MS_FROM:
            t, finite = t * 1e-3, finite * 1e-3  # Unix time in ms without a unit in the name
        absolute = "unix" in base or "epoch" in base or bool(finite.size and _UNIX_S[0] <= finite[0] < _UNIX_S[1])
    _check_samples(src, r, t, np.asarray(kept, dtype=np.int64), lost)
    return RTTTrace(rtt_ms=r, t=t, absolute=absolute, source=src, lost=lost, kind=TraceKind.TABLE)


def _unit_scale(src: str, name: str, what: str) -> float:
    """Seconds per unit of a column's name; 1 (seconds) where the name has none."""
    unit = _split_unit(name)[1]
    if unit is None:
        return 1.0
    if unit not in _UNIT_S:
        raise TraceError(
            src, None, f"column {name!r}: {unit!r} is not a unit of time for the {what} (valid: s, ms, us, ns)"
        )
    return _UNIT_S[unit]


def _number(s: str) -> float | None:
    try:
        return float(s)
    except ValueError:
        return None


def _read_ping(src: str, lines: list[str], tz: _dt.tzinfo | None, interval_s: float | None) -> RTTTrace:
    # one run per PING header (a file may hold several); replies before any header form a run too
    runs: list[dict[str, Any]] = []

    def new_run() -> dict[str, Any]:
        runs.append({"seq": [], "rtt": [], "stamp": [], "line": [], "sent": None, "recv": None, "time_ms": None})
        return runs[-1]

    run = new_run()
    stamped: bool | None = None
    for i, ln in enumerate(lines, start=1):
        if _PING_HEADER.match(ln):
            run = run if not run["seq"] and run["sent"] is None else new_run()
            continue
        st = _PING_STATS.search(ln)
        if st:
            run["sent"], run["recv"] = int(st.group(1)), int(st.group(2))
            run["time_ms"] = None if st.group(3) is None else float(st.group(3))
            continue
        m = _PING_REPLY.match(ln)
        if m is None:
            continue  # "Request timeout", "From … Destination Host Unreachable", blank: no reply
        if "DUP!" in m.group("rest"):
            continue  # a duplicate reply measures nothing new
        has = m.group("stamp") is not None
        if stamped is None:
            stamped = has
        elif has != stamped:
            why = "has a time stamp where the replies before it have none" if has else "has no time stamp"
            raise TraceError(src, i, why + (" where the replies before it have one" if not has else ""))
        run["seq"].append(int(m.group("seq")))
        run["rtt"].append(float(m.group("rtt")))
        run["stamp"].append(_ping_stamp(src, i, m.group("stamp"), tz) if has else 0.0)
        run["line"].append(i)
    runs = [r for r in runs if r["seq"] or r["sent"] is not None]
    lost = 0
    for r in runs:
        seq = _unwrap_seq(r["seq"])
        r["useq"] = seq
        gaps = 0
        if seq:
            first = 0 if min(seq) == 0 else 1
            gaps = max(seq) - first + 1 - len(set(seq))
        lost += max(gaps, (r["sent"] - r["recv"]) if r["sent"] is not None else 0)
    rtt = np.array([v for r in runs for v in r["rtt"]], dtype=np.float64)
    rows = np.array([v for r in runs for v in r["line"]], dtype=np.int64)
    absolute = False
    t: NDArray[np.float64] | None
    if stamped:
        kinds = {type(v) for r in runs for v in r["stamp"]}
        stamps = [v for r in runs for v in r["stamp"]]
        if kinds == {float}:  # ping -D: Unix seconds
            t, absolute = np.array(stamps, dtype=np.float64), True
        elif kinds == {_dt.datetime}:
            if tz is not None:
                t = np.array([s.replace(tzinfo=tz).timestamp() for s in stamps], dtype=np.float64)
                absolute = True
            else:  # the zone is not in the file: times relative to the first reply
                t = np.array([(s - stamps[0]).total_seconds() for s in stamps], dtype=np.float64)
        else:
            raise TraceError(src, None, "mixes Unix-second stamps and date-time stamps")
    else:
        t = _ping_times_from_seq(runs, interval_s)
        if t is not None:  # times from the sequence numbers: order the replies by them
            seq = np.concatenate([np.asarray(r["useq"], dtype=np.int64) for r in runs])
            run_of = np.concatenate([np.full(len(r["useq"]), k) for k, r in enumerate(runs)])
            order = np.lexsort((seq, run_of))  # by run, then by icmp_seq (replies may come reordered)
            rtt, rows = rtt[order], rows[order]
    _check_samples(src, rtt, t, rows, lost)
    return RTTTrace(rtt_ms=rtt, t=t, absolute=absolute, source=src, lost=lost, kind=TraceKind.PING)


def _ping_stamp(src: str, line: int, s: str, tz: _dt.tzinfo | None) -> float | _dt.datetime:
    s = s.strip()
    try:
        return float(s)
    except ValueError:
        pass
    for fmt in _DATE_STAMP:
        try:
            return _dt.datetime.strptime(s, fmt)
        except ValueError:
            continue
    raise TraceError(
        src, line, f"time stamp [{s[:40]}] is neither Unix seconds (ping -D) nor YYYY-MM-DD HH:MM:SS[.ffffff]"
    )


def _unwrap_seq(seq: list[int]) -> list[int]:
    """icmp_seq is 16 bits: a fall by more than half the range is a wrap, not a reordering."""
    out, offset, prev = [], 0, None
    for s in seq:
        if prev is not None and s + offset < prev - 32768:
            offset += 65536
        out.append(s + offset)
        prev = s + offset
    return out


def _ping_times_from_seq(runs: list[dict[str, Any]], interval_s: float | None) -> NDArray[np.float64] | None:
    """Times of unstamped replies: (seq − first)·interval, the runs one after the other; None
    where the interval is neither given nor in every run's statistics line."""
    times: list[float] = []
    start = 0.0
    for r in runs:
        step = interval_s
        if step is None and r["time_ms"] is not None and r["sent"] and r["sent"] > 1:
            step = r["time_ms"] / 1000.0 / (r["sent"] - 1)
        if step is None or step <= 0:
            return None
        if not r["useq"]:
            continue
        first = min(r["useq"])
        ts = [start + (s - first) * step for s in sorted(r["useq"])]
        times += ts
        start = ts[-1] + step
    return np.array(times, dtype=np.float64)


def _show(v: object) -> str:
    s = json.dumps(v) if isinstance(v, (str, bool, list, dict)) else repr(v)
    return s if len(s) <= 40 else s[:37] + "..."


# -- the model -------------------------------------------------------------------------------------
#: Keys of :meth:`RTTModel.from_string`, and the fields they set.
_SPEC_KEYS = {
    "shift": "shift_ms",
    "median": "median_ms",
    "sigma": "sigma",
    "p_spike": "p_spike",
    "spike_ms": "spike_ms",
    "spike_scale": "spike_scale_ms",
    "spike_shape": "spike_shape",
    "max": "max_ms",
    "rho": "rho",
    "burst": "burst",
    "step": "step_s",
}
_SPEC_KIND = "lognormal"
#: Fewer spikes than this leave the GPD's shape unidentifiable: the fit sets it to 0 (an
#: exponential excess, whose scale is the mean excess).
_MIN_SPIKES_FOR_SHAPE = 20
#: The fewest samples :meth:`RTTModel.fit` accepts.
_MIN_FIT_SAMPLES = 20
#: Shifts tried by the fit, as fractions of the smallest body value.
_SHIFT_GRID = np.arange(64) / 64.0


@dataclass(frozen=True, kw_only=True)
class RTTModel:
    """A parametric RTT distribution with time correlation: shifted log-normal body, GPD spikes.

    The model (module docstring, in full): with probability 1 − ``p_spike`` an RTT is
    ``shift + exp(mu + sigma·Z)`` with ``mu = ln(median − shift)``, kept at or below the
    threshold ``spike_ms``; otherwise it is ``spike_ms + Y`` with Y a generalised Pareto excess
    (``spike_scale_ms``, ``spike_shape``) kept at or below ``max_ms``. Successive samples, one per
    ``step_s``, are correlated: spike follows spike with probability ``burst``, and each value is
    its part's quantile at Φ(g) of a Gaussian AR(1) latent g with lag-1 correlation ``rho``.

    Parameters
    ----------
    median_ms : float
        Median of the untruncated body, ms; > ``shift_ms``.
    sigma : float
        Standard deviation of ln(rtt − shift) in the body; in (0, 5].
    shift_ms : float
        The floor below which no RTT falls (propagation and processing), ms; ≥ 0. Default 0.
    p_spike : float
        Share of RTTs above ``spike_ms``; in [0, 1). Default 0: no spikes.
    spike_ms : float, optional
        Threshold u between body and spikes, ms; > ``median_ms``. Default 3·``median_ms``, the
        fit's threshold (three times the median: above the body of every trace we tried, below
        its handover spikes).
    spike_scale_ms : float, optional
        GPD scale of the excess over u, ms; > 0. Default u (an exponential excess of mean u).
    spike_shape : float
        GPD shape ξ: < 0 a bounded tail (endpoint u + scale/|ξ|), 0 exponential, > 0 a power law
        with tail index 1/ξ; in [−1, 5]. Default 0.
    max_ms : float
        The largest RTT drawn, ms; > u, ≤ ``MAX_RTT_MS``. Default ``MAX_RTT_MS``; a fitted model
        uses the trace's maximum (the maximum-likelihood end point of a truncated tail), so it
        never draws a spike longer than the longest measured.
    rho : float
        Lag-1 correlation of the latent Gaussian between successive samples; in (−1, 1).
        Default 0: independent values.
    burst : float, optional
        P(a spike follows a spike); in [0, 1), and at least (2p − 1)/p. Default ``p_spike``:
        spikes independent of each other.
    step_s : float, optional
        Time between successive samples (s), at which ``rho`` applies; None: one sample per
        frame of whatever session uses it.
    """

    median_ms: float
    sigma: float
    shift_ms: float = 0.0
    p_spike: float = 0.0
    spike_ms: float | None = None
    spike_scale_ms: float | None = None
    spike_shape: float = 0.0
    max_ms: float = MAX_RTT_MS
    rho: float = 0.0
    burst: float | None = None
    step_s: float | None = None
    _fb: float = field(init=False, repr=False, compare=False)  # P(body ≤ u) of the untruncated body
    _sc: float = field(init=False, repr=False, compare=False)  # P(Y > max − u) of the untruncated GPD

    def __post_init__(self) -> None:
        def real(name: str, lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False) -> float:
            v = getattr(self, name)
            ok = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(v)
            ok = ok and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
            if not ok:
                lb, hb = "(" if lo_open else "[", ")" if hi_open else "]"
                raise ValueError(f"RTTModel: {name} = {v!r} must be a number in {lb}{lo:g}, {hi:g}{hb}")
            object.__setattr__(self, name, float(v))
            return float(v)

        shift = real("shift_ms", 0.0, MAX_RTT_MS)
        median = real("median_ms", shift, MAX_RTT_MS, lo_open=True)
        real("sigma", 0.0, 5.0, lo_open=True)
        real("p_spike", 0.0, 1.0, hi_open=True)
        if self.spike_ms is None:
            object.__setattr__(self, "spike_ms", min(3.0 * median, MAX_RTT_MS))
        u = real("spike_ms", median, MAX_RTT_MS, lo_open=True)
        if self.spike_scale_ms is None:
            object.__setattr__(self, "spike_scale_ms", u)
        real("spike_scale_ms", 0.0, MAX_RTT_MS, lo_open=True)
        real("spike_shape", -1.0, 5.0)
        real("max_ms", u, MAX_RTT_MS, lo_open=True)
        real("rho", -1.0, 1.0, lo_open=True, hi_open=True)
        if self.burst is None:
            object.__setattr__(self, "burst", self.p_spike)
        real("burst", 0.0, 1.0, hi_open=True)
        if self.p_spike * (1.0 - self.burst) > 1.0 - self.p_spike:  # P(0 → 1) would pass 1
            least = (2 * self.p_spike - 1) / self.p_spike
            raise ValueError(
                f"RTTModel: burst = {self.burst!r} is too small for p_spike = {self.p_spike!r}: spikes that short"
                f" cannot fill {self.p_spike:.0%} of the time (need burst >= {least:.4g})"
            )
        if self.step_s is not None:
            real("step_s", 0.0, 3600.0, lo_open=True)
        # Φ((ln(u − shift) − mu)/sigma): the body's mass at or below the threshold
        object.__setattr__(self, "_fb", float(special.ndtr((math.log(u - shift) - self.mu) / self.sigma)))
        object.__setattr__(self, "_sc", _gpd_sf(self.max_ms - u, self.spike_scale_ms, self.spike_shape))

    @property
    def mu(self) -> float:
        """Mean of ln(rtt − shift) in the body: ln(median − shift)."""
        return math.log(self.median_ms - self.shift_ms)

    # -- the distribution ---------------------------------------------------------------------------
    def quantile(self, q: ArrayLike) -> NDArray[np.float64]:
        """The RTT (ms) below which a share q of the model's values lies, same shape as q."""
        q = np.asarray(q, dtype=np.float64)
        if np.any(~(q >= 0) | (q > 1)):
            raise ValueError("quantile levels must lie in [0, 1]")
        p = self.p_spike
        out = np.empty_like(q)
        body = q < 1.0 - p  # the mixture: the body's quantiles below 1 − p, the spikes' above
        out[body] = self._body_ppf(q[body] / (1.0 - p))
        if p > 0:
            out[~body] = self._spike_ppf(np.clip((1.0 - q[~body]) / p, 0.0, 1.0))
        return out

    def _body_ppf(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        """The body's quantile at v: shift + exp(mu + sigma·Φ⁻¹(v·F_b(u))), so it stays ≤ u."""
        y = np.clip(v * self._fb, 1e-300, 1.0)
        return np.minimum(self.shift_ms + np.exp(self.mu + self.sigma * special.ndtri(y)), self.spike_ms)

    def _spike_ppf(self, sf: NDArray[np.float64]) -> NDArray[np.float64]:
        """The spikes' quantile at 1 − sf (sf given, exact near 1): u + G⁻¹(w·F_c) with
        F_c = G(max − u), where 1 − w·F_c = S_c + (1 − S_c)·(1 − w)."""
        tail = self._sc + (1.0 - self._sc) * sf  # P(Y > y) of the untruncated GPD
        out = self.spike_ms + _gpd_isf(tail, self.spike_scale_ms, self.spike_shape)
        return np.minimum(out, self.max_ms)  # the cap, exact where rounding would pass it

    def sample(self, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
        """n successive RTTs (ms), one per ``step_s``, shape (n,).

        The latent g is a stationary Gaussian AR(1) (g_0 ~ N(0, 1), then
        g_k = rho·g_{k−1} + √(1 − rho²)·e_k); the states are a stationary Markov chain (the first
        spike with probability p, then runs of geometric length: a spike run leaves with
        probability 1 − burst, a body run with p·(1 − burst)/(1 − p)); each value is its state's
        quantile at Φ(g_k). Draws ``n`` normals from ``rng``, then the runs.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"n must be a count >= 0, got {n!r}")
        e = rng.standard_normal(int(n))
        g = e.copy()
        if self.rho != 0.0 and n > 1:
            x = math.sqrt(1.0 - self.rho**2) * e
            x[0] = e[0]  # g_0 from the stationary law N(0, 1)
            g = signal.lfilter([1.0], [1.0, -self.rho], x)  # g_k = rho·g_{k−1} + x_k
        out = self._body_ppf(special.ndtr(g))
        if self.p_spike > 0 and n:
            spike = self._states(int(n), rng)
            out[spike] = self._spike_ppf(special.ndtr(-g[spike]))  # sf = Φ(−g), exact in the tail
        return out

    def _states(self, n: int, rng: np.random.Generator) -> NDArray[np.bool_]:
        """n states of the stationary chain (True: spike), drawn run by run."""
        p, q = self.p_spike, float(self.burst if self.burst is not None else self.p_spike)  # None: set in __post_init__
        leave = (p * (1.0 - q) / (1.0 - p), 1.0 - q)  # P(leave) of a body run, of a spike run
        out = np.zeros(n, dtype=bool)
        state = bool(rng.random() < p)
        k = 0
        while k < n:
            length = int(rng.geometric(leave[state]))  # ≥ 1; memoryless, so the first run too
            out[k : k + length] = state
            k += length
            state = not state
        return out

    # -- fitting ------------------------------------------------------------------------------------
    @classmethod
    def fit(cls, trace: RTTTrace, *, spike_ratio: float = 3.0) -> RTTModel:
        """Fit the model to a trace.

        1. The threshold u is ``spike_ratio`` × the median; the samples above it are the spikes,
           and their share is ``p_spike`` (the model puts exactly that share above u).
        2. Body (samples ≤ u): for each shift s on a grid over [0, min), (mu, sigma) by maximum
           likelihood on ln(x − s) (their mean and standard deviation); the shift kept is the
           one whose fitted log-normal is nearest the sample in Kolmogorov–Smirnov distance. The
           likelihood alone would push s to the minimum, where it is unbounded (a known
           degeneracy of the three-parameter log-normal), and a shift read off one low
           quantile is biased by the body's own spread; the distance is robust to both and to
           the ties of integer-millisecond logs.
        3. Spikes: the GPD of the excesses x − u by maximum likelihood (scipy), or with fewer
           than 20 spikes an exponential excess (shape 0, scale the mean excess); ``max_ms`` is
           the trace's maximum.
        4. Time, over successive samples at most 1.5 median steps apart (not across a gap
           between runs): ``burst`` is the share of spikes followed by a spike (``p_spike`` with
           fewer than 5 such pairs); ``rho`` the lag-1 correlation of the normal scores
           Φ⁻¹((rank − ½)/n), ranked within body and within spikes (the model's values are their
           state's quantiles of the one latent, so these scores estimate it); ``step_s`` that median
           step, None for a trace without times (one sample per frame).

        Parameters
        ----------
        trace : RTTTrace
            At least 20 samples.
        spike_ratio : float
            u / median, > 1.

        Raises
        ------
        TraceError
            A trace with fewer than 20 samples, or whose body has a single value.
        """
        src = trace.source or "<trace>"
        if not (math.isfinite(spike_ratio) and spike_ratio > 1):
            raise ValueError(f"spike_ratio must be a number > 1, got {spike_ratio!r}")
        x = trace.rtt_ms
        n = x.size
        if n < _MIN_FIT_SAMPLES:
            raise TraceError(src, None, f"has {n} samples; fitting an RTT model needs at least {_MIN_FIT_SAMPLES}")
        med = float(np.median(x))
        u = spike_ratio * med
        body = np.sort(x[x <= u])
        spikes = x[x > u]
        if body.size < _MIN_FIT_SAMPLES or body[-1] <= body[0]:
            raise TraceError(src, None, "has too few distinct values at or below the spike threshold to fit a body")
        if body[0] <= 0:  # 0 ms is below a log's resolution, not a round trip: read as half its smallest value
            body = np.maximum(body, 0.5 * body[body > 0][0])
        shift, mu, sigma = _fit_body(body)
        median_ms = shift + math.exp(mu)
        u = max(u, median_ms * (1 + 1e-9))  # the body's median lies below the threshold
        k = spikes.size
        p = k / n
        scale: float | None = None
        shape = 0.0
        top = MAX_RTT_MS
        if k:
            excess = spikes - u
            scale, shape = _fit_gpd(excess)
            top = float(spikes.max())
        rho, burst, step = _fit_time(x, x > u, trace.t, p)
        return cls(
            median_ms=median_ms,
            sigma=sigma,
            shift_ms=shift,
            p_spike=p,
            spike_ms=u,
            spike_scale_ms=scale,
            spike_shape=shape,
            max_ms=top,
            rho=rho,
            burst=burst,
            step_s=step,
        )

    # -- strings --------------------------------------------------------------------------------------
    @classmethod
    def from_string(cls, spec: str) -> RTTModel:
        """A model from ``lognormal:key=value,…`` (the syntax of a ``--rtt-model`` option).

        Keys (ms unless said): ``median`` and ``sigma`` (required), ``shift``, ``p_spike``,
        ``spike_ms`` (threshold), ``spike_scale``, ``spike_shape``, ``spike_median`` (the median
        of the spikes, instead of ``spike_scale``: scale = (spike_median − u)·ξ/(2^ξ − 1), or
        (spike_median − u)/ln 2 at ξ = 0, ignoring the cap), ``max``, ``rho``, ``burst``, ``step`` (s).
        Defaults as :class:`RTTModel`. Example:
        ``lognormal:shift=40,median=80,sigma=0.3,p_spike=0.02,spike_median=400,burst=0.7,rho=0.9,step=0.05``.
        :meth:`to_string` writes the exact inverse, :meth:`describe` a rounded one.

        Raises
        ------
        ValueError
            Naming the spec and the key: another kind, an unknown or repeated key, a value that
            is not a number, a missing ``median`` or ``sigma``, a value out of its range.
        """
        if not isinstance(spec, str):
            raise ValueError(f"an RTT model is a string such as '{_SPEC_KIND}:median=80,sigma=0.3', got {spec!r}")
        where = f"RTT model {spec!r}"
        kind, sep, rest = spec.strip().partition(":")
        if kind.strip().lower() != _SPEC_KIND or not sep:
            example = f"{_SPEC_KIND}:median=80,sigma=0.3"
            raise ValueError(f"{where}: must start with '{_SPEC_KIND}:' (the one kind of model; e.g. '{example}')")
        valid = ", ".join([*_SPEC_KEYS, "spike_median"])
        values: dict[str, float] = {}
        for item in rest.split(","):
            if not item.strip():
                continue
            key, eq, value = (s.strip() for s in item.partition("="))
            if key not in _SPEC_KEYS and key != "spike_median":
                raise ValueError(f"{where}: unknown key {key!r} (valid: {valid})")
            if not eq:
                raise ValueError(f"{where}: {key!r} needs a value ({key}=NUMBER)")
            if key in values:
                raise ValueError(f"{where}: {key!r} is given twice")
            try:
                values[key] = float(value)
            except ValueError:
                raise ValueError(f"{where}: {key} = {value!r} is not a number") from None
        missing = [k for k in ("median", "sigma") if k not in values]
        if missing:
            raise ValueError(f"{where}: needs {' and '.join(missing)} (valid keys: {valid})")
        if "spike_median" in values:
            if "spike_scale" in values:
                raise ValueError(f"{where}: give spike_scale or spike_median, not both")
            sm = values.pop("spike_median")
            u = values.get("spike_ms", 3.0 * values["median"])
            xi = values.get("spike_shape", 0.0)
            if not sm > u:
                raise ValueError(f"{where}: spike_median = {sm:g} must be above the threshold spike_ms = {u:g}")
            values["spike_scale"] = (sm - u) / (math.log(2.0) if xi == 0 else (2.0**xi - 1.0) / xi)
        try:
            return cls(**{_SPEC_KEYS[k]: v for k, v in values.items()})
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None

    def to_string(self) -> str:
        """The model as ``lognormal:key=value,…``, exact: ``from_string(m.to_string()) == m``."""
        return self._spec(repr)

    def describe(self) -> str:
        """One line with the fitted parameters, to 4 significant digits, in the
        :meth:`from_string` syntax (so it can be given back as ``--rtt-model``)."""
        return self._spec(lambda v: f"{v:.4g}")

    def _spec(self, fmt: Any) -> str:
        parts = []
        for key, name in _SPEC_KEYS.items():
            v = getattr(self, name)
            if v is not None:
                parts.append(f"{key}={fmt(float(v))}")
        return f"{_SPEC_KIND}:" + ",".join(parts)


def _gpd_sf(y: float | NDArray[np.float64], scale: float, shape: float) -> Any:
    """P(Y > y) of a generalised Pareto distribution: (1 + ξy/σ)^(−1/ξ), exp(−y/σ) at ξ = 0."""
    y = np.asarray(y, dtype=np.float64)
    if abs(shape) < 1e-12:
        out = np.exp(-y / scale)
    else:
        base = 1.0 + shape * y / scale
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(base > 0, np.power(np.maximum(base, 1e-300), -1.0 / shape), 0.0)
    return float(out) if out.ndim == 0 else out


def _gpd_isf(tail: NDArray[np.float64], scale: float, shape: float) -> NDArray[np.float64]:
    """y with P(Y > y) = tail: σ/ξ·(tail^(−ξ) − 1), −σ·ln(tail) at ξ = 0."""
    tail = np.clip(tail, 1e-300, 1.0)
    if abs(shape) < 1e-12:
        return -scale * np.log(tail)
    return scale / shape * np.expm1(-shape * np.log(tail))


def _fit_body(body: NDArray[np.float64]) -> tuple[float, float, float]:
    """(shift, mu, sigma) of a sorted body sample (module docstring of RTTModel.fit, step 2)."""
    n = body.size
    lo = np.arange(n) / n  # the empirical CDF just below and at each order statistic
    hi = np.arange(1, n + 1) / n
    best: tuple[float, float, float, float] | None = None
    for s in body[0] * _SHIFT_GRID:
        ln = np.log(body - s)
        mu, sigma = float(ln.mean()), float(ln.std())
        if not sigma > 0:
            continue
        f = special.ndtr((ln - mu) / sigma)
        ks = float(max(np.max(hi - f), np.max(f - lo)))
        if best is None or ks < best[0]:
            best = (ks, float(s), mu, sigma)
    assert best is not None  # the body has two distinct values: sigma > 0 at s = 0
    return best[1], best[2], min(best[3], 5.0)


def _fit_gpd(excess: NDArray[np.float64]) -> tuple[float, float]:
    """(scale, shape) of the excesses over the threshold (RTTModel.fit, step 3)."""
    mean = float(np.mean(excess))
    if excess.size < _MIN_SPIKES_FOR_SHAPE or not np.ptp(excess) > 0:
        return max(mean, 1e-6), 0.0
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")  # the optimiser's intermediate overflows are not news
        try:
            shape, _, scale = stats.genpareto.fit(excess, floc=0.0)
        except (ValueError, RuntimeError, FloatingPointError):  # pragma: no cover - optimiser failure
            return max(mean, 1e-6), 0.0
    if not (math.isfinite(shape) and math.isfinite(scale) and scale > 0):  # pragma: no cover
        return max(mean, 1e-6), 0.0
    return float(scale), float(np.clip(shape, -1.0, 5.0))


def _fit_time(
    x: NDArray[np.float64], spike: NDArray[np.bool_], t: NDArray[np.float64] | None, p: float
) -> tuple[float, float, float | None]:
    """(rho, burst, step_s) of a series and its spike states (RTTModel.fit, step 4)."""
    ok = np.ones(x.size - 1, dtype=bool)  # (n − 1,) successive pairs that are neighbours in time
    step = None
    if t is not None:
        d = np.diff(t)
        pos = d[d > 0]
        if pos.size:
            step = float(np.median(pos))
            ok = d <= 1.5 * step
    after_spike = ok & spike[:-1]
    burst = float(np.mean(spike[1:][after_spike])) if after_spike.sum() >= 5 else p
    burst = float(np.clip(burst, 0.0, 0.999))
    z = np.empty(x.size)  # normal scores within each state
    for part in (spike, ~spike):
        if part.any():
            z[part] = special.ndtri((stats.rankdata(x[part]) - 0.5) / part.sum())  # ties share their mean rank
    a, b = z[:-1][ok], z[1:][ok]
    if a.size < 10 or not (np.std(a) > 0 and np.std(b) > 0):
        return 0.0, burst, step
    rho = float(np.corrcoef(a, b)[0, 1])
    return float(np.clip(rho, -0.999, 0.999)), burst, step


# -- alignment -------------------------------------------------------------------------------------
def delays_for_session(
    trace: RTTTrace | RTTModel,
    t: ArrayLike,
    *,
    seed: int,
    session_index: int,
    share: float = 1.0,
    start_time: float | None = None,
    mode: Alignment | str = Alignment.CYCLE,
) -> NDArray[np.float64]:
    """The delay D_n (s) that frame n of a session meets, shape (N,): ``share`` × RTT / 1000.

    Between two measurements the RTT is the latest one (zero-order hold, module docstring).

    * ``"cycle"`` — a trace with times is laid over the session from a random offset in
      [0, period), period = its span + one median step, and repeated as often as the session
      needs; a gap longer than ``MAX_HOLD_STEPS`` median steps (between runs) counts as one
      step, so no value is held across it. A trace without times gives one sample per frame,
      in order, from a random start sample. A model draws a fresh series per session, one
      sample per ``step_s`` (per frame where it has none), held between samples. The offset
      (or the series) comes from ``np.random.default_rng([seed, session_index])``: the same for
      the same seed and session, different between sessions.
    * ``"wallclock"`` — the RTT at each frame's absolute time ``start_time + t_n``; both the
      trace (Unix times) and the session (``start_time``) need absolute clocks, and the trace
      must cover the session (its first sample to its last plus one median step) without a gap
      over ``MAX_HOLD_STEPS`` median steps before any frame.

    Parameters
    ----------
    trace : RTTTrace or RTTModel
    t : array_like, shape (N,)
        The session's frame times, s, non-decreasing.
    seed, session_index : int
        ≥ 0; they fix the offset (``"cycle"``).
    share : float
        The part of the round trip the prediction must cover, in (0, 1]: 1 is the whole round
        trip, what the fixed-delay evaluation uses (m = ⌈RTT·fps⌉); 0.5 the one-way delay of a
        symmetric link.
    start_time : float, optional
        Absolute time (Unix s) of t = 0 (``Session.meta["start_time"]``), for ``"wallclock"``.
    mode : Alignment or str
        ``"cycle"`` (default) or ``"wallclock"``.

    Returns
    -------
    ndarray, shape (N,)
        D_n in s.

    Raises
    ------
    TraceError
        Wall-clock alignment with a trace without Unix times, or one that does not cover the
        session.
    ValueError
        A bad argument (share, seed, mode, t), or wall-clock alignment without ``start_time`` or
        with a model.
    """
    try:
        mode = Alignment(mode)
    except ValueError:
        raise ValueError(f"mode must be one of {', '.join(repr(a.value) for a in Alignment)}, got {mode!r}") from None
    if isinstance(share, bool) or not isinstance(share, (int, float, np.integer, np.floating)) or not 0 < share <= 1:
        raise ValueError(f"share must be a number in (0, 1], got {share!r}")
    for name, v in (("seed", seed), ("session_index", session_index)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
    tt = np.asarray(t, dtype=np.float64)
    if tt.ndim != 1 or tt.size == 0:
        raise ValueError(f"t must have shape (N,) with N >= 1, got {tt.shape}")
    if not np.all(np.isfinite(tt)) or np.any(np.diff(tt) < 0):
        raise ValueError("t must be finite and non-decreasing (the session's frame times, s)")
    rel = tt - tt[0]  # (N,) s from the session's first frame
    rng = np.random.default_rng([int(seed), int(session_index)])
    if isinstance(trace, RTTModel):
        if mode is Alignment.WALLCLOCK:
            raise ValueError("wall-clock alignment needs a measured trace with Unix times; a model has no clock")
        rtt = _model_series(trace, rel, rng)
    elif mode is Alignment.WALLCLOCK:
        rtt = _wallclock(trace, tt, start_time)
    else:
        rtt = _cycle(trace, rel, rng)
    return float(share) * rtt / 1000.0


def _hold(times: NDArray[np.float64], values: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
    """values at the latest time ≤ q + ``_HOLD_EPS_S`` (the last of equal times); q ≥ times[0].

    The tolerance makes a frame that falls on a sample's time (k·step computed two ways, a
    start time added) see that sample, not the one before, whatever the rounding.
    """
    k = np.searchsorted(times, q + _HOLD_EPS_S, side="right") - 1
    return values[np.clip(k, 0, None)]


def _cycle(trace: RTTTrace, rel: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
    r = trace.rtt_ms
    if trace.t is None:  # one sample per frame, in order, from a random start
        start = int(rng.integers(r.size))
        return r[(start + np.arange(rel.size)) % r.size]
    step = trace.step_s
    if step is None:  # a single sample, or all at one stamp: the latest holds throughout
        return np.full(rel.size, r[-1])
    d = np.diff(trace.t)
    d = np.where(d > MAX_HOLD_STEPS * step, step, d)  # a gap between runs: join them
    tau = np.concatenate([[0.0], np.cumsum(d)])  # (n,) s from the first sample
    period = float(tau[-1] + step)  # the last sample holds for one step before the first comes again
    offset = float(rng.uniform(0.0, period))
    return _hold(tau, r, np.mod(offset + rel, period))


def _model_series(model: RTTModel, rel: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
    if model.step_s is None:
        return model.sample(rel.size, rng)
    k = int(math.floor(rel[-1] / model.step_s + 1e-9)) + 1  # samples at 0, step, … up to the last frame
    series = model.sample(k, rng)
    return _hold(np.arange(k) * model.step_s, series, rel)


def _wallclock(trace: RTTTrace, t: NDArray[np.float64], start_time: float | None) -> NDArray[np.float64]:
    src = trace.source or "<trace>"
    if trace.t is None or not trace.absolute:
        what = "no times" if trace.t is None else "only relative times"
        raise TraceError(
            src,
            None,
            f"has {what}; wall-clock alignment needs Unix time stamps (a time column in Unix s or ms,"
            " ping -D, or date-time stamps with their zone): use mode='cycle' instead",
        )
    if start_time is None or not math.isfinite(start_time):
        raise ValueError(
            "wall-clock alignment needs the session's start_time (Unix s; Session.meta['start_time']),"
            f" got {start_time!r}"
        )
    when = float(start_time) + t  # (N,) Unix s
    step = trace.step_s or 0.0
    first, last = float(trace.t[0]), float(trace.t[-1]) + step
    if when[0] < first - _HOLD_EPS_S or when[-1] > last + _HOLD_EPS_S:
        raise TraceError(
            src,
            None,
            f"covers {_utc(first)} to {_utc(last)} but the session runs from {_utc(when[0])} to"
            f" {_utc(when[-1])}: wall-clock alignment needs a trace that covers the whole session",
        )
    k = np.searchsorted(trace.t, when + _HOLD_EPS_S, side="right") - 1  # (N,) the latest sample at each frame
    age = np.maximum(when - trace.t[k], 0.0)
    if step > 0:
        stale = np.flatnonzero(age > MAX_HOLD_STEPS * step)
        if stale.size:
            n = int(stale[0])
            raise TraceError(
                src,
                None,
                f"has no measurement in the {age[n]:.1f} s before frame {n} ({_utc(when[n])}): a gap of more"
                f" than {MAX_HOLD_STEPS:g} steps ({MAX_HOLD_STEPS * step:.3g} s) is not held over",
            )
    return trace.rtt_ms[k]


def _utc(unix_s: float) -> str:
    return _dt.datetime.fromtimestamp(unix_s, tz=_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + " UTC"
