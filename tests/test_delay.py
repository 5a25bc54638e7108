"""Time-varying delay (issue 17): reading RTT traces, the RTT model, the delay at each frame, and
the targets ψ(t_n + h_n).

What this file proves:

* ``read_rtt_trace`` reads each format from a file written here — tables with named and with
  detected columns (comma, tab, whitespace like the CICV 5G logs), bare samples (JSON list, one
  column with and without a header), ping output with no stamps, ping -D stamps and date-time
  stamps — with the units of the column names, absolute time where the values are Unix time,
  and lost packets counted (a missing icmp_seq, the statistics line, an empty field, a null);
* every bad trace is one ``TraceError`` line naming the file and the row at fault;
* ``RTTTrace.summary`` equals statistics written out from sorted values;
* ``RTTModel.fit`` recovers a known model from a large sample of it (``rho`` and ``burst`` not
  read across gaps); its quantile function is what it samples; ``rho`` is the lag-1 correlation
  of ln(rtt − shift) without spikes, spikes follow spikes with probability ``burst`` in runs of
  geometric length, and the series is stationary from its first sample;
  ``from_string`` / ``to_string`` round-trip and refuse bad specs naming the key;
* ``delays_for_session`` holds the latest sample (hand values, by wall clock), cycles with an
  offset fixed by (seed, session) and different between sessions, joins runs across a gap,
  scales by ``share``, and refuses what it cannot align;
* ``delayed_targets`` equals values written out by hand (interpolation, NaN gaps, past the end),
  and with a constant horizon m/fps on a uniform clock equals ``aligned_targets`` exactly, and
  ``scored_mask_delay`` equals ``scored_mask``.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import ndtri

from evaluation.delay import (
    MAX_HOLD_STEPS,
    MAX_RTT_MS,
    Alignment,
    RTTModel,
    RTTTrace,
    TraceError,
    TraceKind,
    delays_for_session,
    read_rtt_trace,
)
from evaluation.scoring import aligned_targets, delayed_targets, scored_mask, scored_mask_delay

T0 = 1_716_846_790.0  # a Unix time (2024-05-27), for absolute traces


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def raises_at(path: Path, row: int | None, *words: str, **kwargs: object) -> TraceError:
    """read_rtt_trace(path) raises a one-line TraceError naming the file, the row and ``words``."""
    with pytest.raises(TraceError) as info:
        read_rtt_trace(path, **kwargs)
    exc = info.value
    msg = str(exc)
    assert exc.file == str(path) and msg.startswith(str(path)), msg
    assert exc.row == row, msg
    if row is not None:
        assert f" {row}: " in msg, msg
    assert "\n" not in msg, msg
    for w in words:
        assert w in msg, msg
    return exc


# == 1. reading each format =========================================================================
def test_csv_with_named_columns_and_their_units(tmp_path: Path) -> None:
    p = write(tmp_path, "a.csv", "# a comment\nstamp_ms,lat_us,host\n1000,83500,a\n1250,91000,b\n1500,80250,c\n")
    tr = read_rtt_trace(p, time_column="stamp_ms", rtt_column="lat_us")
    np.testing.assert_array_equal(tr.t, [1.0, 1.25, 1.5])  # ms -> s
    np.testing.assert_array_equal(tr.rtt_ms, [83.5, 91.0, 80.25])  # us -> ms
    assert not tr.absolute and tr.kind is TraceKind.TABLE and tr.lost == 0 and tr.source == str(p)
    # the same names are not detected by themselves: they are not in the lists
    raises_at(p, None, "no RTT column", "stamp_ms, lat_us, host")
    raises_at(p, None, "no column 'ping_ms'", rtt_column="ping_ms")


def test_csv_with_detected_columns(tmp_path: Path) -> None:
    p = write(tmp_path, "a.csv", "t_unix_s,rtt_ms,file\n1716846790.5,50.3,x.out\n1716846790.7,37.7,x.out\n")
    tr = read_rtt_trace(p)
    np.testing.assert_array_equal(tr.t, [1716846790.5, 1716846790.7])
    np.testing.assert_array_equal(tr.rtt_ms, [50.3, 37.7])
    assert tr.absolute
    # relative seconds without a unit; an RTT column in seconds is converted to ms
    tr = read_rtt_trace(write(tmp_path, "b.csv", "value,time,latency_s\n9,0.0,0.080\n9,0.5,0.1\n"))
    np.testing.assert_array_equal(tr.t, [0.0, 0.5])
    np.testing.assert_allclose(tr.rtt_ms, [80.0, 100.0], rtol=1e-12)
    assert not tr.absolute
    # Unix time in ms without a unit in the name; "rtt" wins over "delay"; case and (unit) forms
    tr = read_rtt_trace(write(tmp_path, "c.csv", "Timestamp,Delay,RTT (ms)\n1716846790000,1,42\n1716846790200,2,43\n"))
    np.testing.assert_allclose(tr.t, [T0, T0 + 0.2], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(tr.rtt_ms, [42, 43])
    assert tr.absolute


def test_whitespace_table_like_the_cicv_logs(tmp_path: Path) -> None:
    text = (
        "pub_time(ms) sub_time(ms) delay(ms) utmX(m) utmY(m) cellid(db) sinr(db)\n"
        "1721032857449 1721032857475 26 328961.76 3463469.55 5C422503D 15 \n"
        "1721032857504 1721032857524 20 328961.76 3463469.55 5C422503D 15 \n"
        "1721032857560 1721032857630 70 328961.76 3463469.55 5C422503E 12 \n"
    )
    tr = read_rtt_trace(write(tmp_path, "run.txt", text))
    np.testing.assert_allclose(tr.t, [1721032857.449, 1721032857.504, 1721032857.560], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(tr.rtt_ms, [26, 20, 70])  # delay(ms), the send time pub_time(ms)
    assert tr.absolute and tr.lost == 0
    # tab-separated, and an empty RTT field is a lost packet
    tr = read_rtt_trace(write(tmp_path, "tab.tsv", "time\trtt\n0\t10\n1\t\n2\t30\n"))
    np.testing.assert_array_equal(tr.rtt_ms, [10, 30])
    np.testing.assert_array_equal(tr.t, [0, 2])
    assert tr.lost == 1


def test_bare_samples(tmp_path: Path) -> None:
    tr = read_rtt_trace(write(tmp_path, "s.json", "[80, 81.5, null, 120]"))
    np.testing.assert_array_equal(tr.rtt_ms, [80, 81.5, 120])
    assert tr.t is None and tr.lost == 1 and tr.kind is TraceKind.JSON and not tr.absolute
    tr = read_rtt_trace(write(tmp_path, "one.csv", "80\n81.5\n# a comment\n120\n"))
    np.testing.assert_array_equal(tr.rtt_ms, [80, 81.5, 120])
    assert tr.t is None
    tr = read_rtt_trace(write(tmp_path, "named.csv", "rtt_s\n0.08\n0.0815\n"))
    np.testing.assert_allclose(tr.rtt_ms, [80, 81.5], rtol=1e-12)
    tr = read_rtt_trace(write(tmp_path, "other.csv", "value\n7\n8\n"))  # one column: the RTTs
    np.testing.assert_array_equal(tr.rtt_ms, [7, 8])


PING_PLAIN = """\
PING 35.245.244.238 (35.245.244.238) 38(66) bytes of data.
46 bytes from 35.245.244.238: icmp_seq=1 ttl=56 time=93.6 ms
46 bytes from 35.245.244.238: icmp_seq=2 ttl=56 time=56.8 ms
no answer yet for icmp_seq=3
46 bytes from 35.245.244.238: icmp_seq=4 ttl=56 time=1002 ms
46 bytes from 35.245.244.238: icmp_seq=4 ttl=56 time=1003 ms (DUP!)
46 bytes from 35.245.244.238: icmp_seq=5 ttl=56 time=54.0 ms

--- 35.245.244.238 ping statistics ---
5 packets transmitted, 4 received, +1 duplicates, 20% packet loss, time 800ms
rtt min/avg/max/mdev = 54.0/301.6/1002/405.3 ms
"""


def test_ping_without_stamps_times_from_the_interval(tmp_path: Path) -> None:
    p = write(tmp_path, "p.out", PING_PLAIN)
    tr = read_rtt_trace(p)
    np.testing.assert_array_equal(tr.rtt_ms, [93.6, 56.8, 1002, 54.0])  # the duplicate skipped
    # 800 ms over 5 - 1 intervals: 0.2 s; times (seq - 1)·0.2
    np.testing.assert_allclose(tr.t, [0.0, 0.2, 0.6, 0.8], rtol=0, atol=1e-12)
    assert tr.lost == 1 and tr.kind is TraceKind.PING and not tr.absolute
    tr = read_rtt_trace(p, interval_s=1.0)
    np.testing.assert_allclose(tr.t, [0.0, 1.0, 3.0, 4.0], rtol=0, atol=1e-12)
    # no statistics line and no interval: no times
    tr = read_rtt_trace(write(tmp_path, "q.out", "\n".join(PING_PLAIN.splitlines()[:7])))
    assert tr.t is None and tr.lost == 1


def test_ping_losses_at_the_end_and_in_several_runs(tmp_path: Path) -> None:
    run = (
        "PING h (1.2.3.4) 56(84) bytes of data.\n"
        "64 bytes from h (1.2.3.4): icmp_seq=1 ttl=56 time=10 ms\n"
        "64 bytes from h (1.2.3.4): icmp_seq=3 ttl=56 time=11 ms\n"
        "--- h ping statistics ---\n"
        "6 packets transmitted, 2 received, 66% packet loss, time 1000ms\n"
    )
    tr = read_rtt_trace(write(tmp_path, "p.out", run))
    assert tr.lost == 4  # seq 2 missing (1), and 6 - 2 = 4 by the statistics line: the larger
    tr = read_rtt_trace(write(tmp_path, "two.out", run + run.replace("time=1", "time=2")))
    assert tr.lost == 8 and len(tr) == 4
    np.testing.assert_array_equal(tr.rtt_ms, [10, 11, 20, 21])
    np.testing.assert_allclose(tr.t, [0.0, 0.4, 0.6, 1.0], rtol=0, atol=1e-12)  # runs one after the other
    # a log starting at icmp_seq=0 (BSD) has lost nothing before its first reply
    bsd = "64 bytes from h: icmp_seq=0 ttl=56 time=10 ms\n64 bytes from h: icmp_seq=1 ttl=56 time=10 ms\n"
    assert read_rtt_trace(write(tmp_path, "bsd.out", bsd)).lost == 0
    # the first reply of Linux ping is icmp_seq=1: starting at 2 means one was lost
    assert read_rtt_trace(write(tmp_path, "late.out", bsd.replace("=0 ", "=2 ").replace("=1 ", "=3 "))).lost == 1


def test_ping_with_unix_stamps(tmp_path: Path) -> None:
    text = (
        f"[{T0:.6f}] PING 8.8.8.8 (8.8.8.8) 56(84) bytes of data.\n"
        f"[{T0 + 0.1:.6f}] 64 bytes from 8.8.8.8: icmp_seq=1 ttl=117 time=83.5 ms\n"
        f"[{T0 + 1.1:.6f}] 64 bytes from 8.8.8.8: icmp_seq=2 ttl=117 time=84.0 ms\n"
        f"[{T0 + 3.1:.6f}] 64 bytes from 8.8.8.8: icmp_seq=4 ttl=117 time=90.25 ms\n"
    )
    tr = read_rtt_trace(write(tmp_path, "d.out", text))
    np.testing.assert_allclose(tr.t, [T0 + 0.1, T0 + 1.1, T0 + 3.1], rtol=0, atol=1e-5)
    np.testing.assert_array_equal(tr.rtt_ms, [83.5, 84.0, 90.25])
    assert tr.absolute and tr.lost == 1


def test_ping_with_date_stamps(tmp_path: Path) -> None:
    text = (
        "Start time: 1716846790887\n"
        "[2024-05-27 17:53:11.030172] PING 35.245.244.238 (35.245.244.238) 38(66) bytes of data.\n"
        "[2024-05-27 17:53:11.030743] 46 bytes from 35.245.244.238: icmp_seq=1 ttl=56 time=93.6 ms\n"
        "[2024-05-27 17:53:11.193742] 46 bytes from 35.245.244.238: icmp_seq=2 ttl=56 time=56.8 ms\n"
        "[2024-05-27 17:53:12] 46 bytes from 35.245.244.238: icmp_seq=3 ttl=56 time=56.4 ms\n"
        "[2024-05-27 17:53:40.940205] 4 packets transmitted, 3 received, 25% packet loss, time 600ms\n"
    )
    p = write(tmp_path, "m.out", text)
    tr = read_rtt_trace(p)  # the zone is not in the file: relative to the first reply
    np.testing.assert_allclose(tr.t, [0.0, 0.162999, 0.969257], rtol=0, atol=1e-9)
    assert not tr.absolute and tr.lost == 1
    edt = dt.timezone(dt.timedelta(hours=-4))
    tr = read_rtt_trace(p, tz=edt)
    # 17:53:11.030743 EDT = 21:53:11.030743 UTC = 1716846791.030743
    np.testing.assert_allclose(tr.t[0], 1716846791.030743, rtol=0, atol=1e-6)
    assert tr.absolute


# == 2. bad traces ====================================================================================
def test_empty_traces(tmp_path: Path) -> None:
    raises_at(write(tmp_path, "e.csv", ""), None, "no RTT sample")
    raises_at(write(tmp_path, "c.csv", "# only\n# comments\n"), None, "no RTT sample")
    raises_at(write(tmp_path, "h.csv", "t,rtt\n"), None, "no rows")
    raises_at(write(tmp_path, "j.json", "[]"), None, "no RTT sample")
    raises_at(write(tmp_path, "n.json", "[null, null]"), None, "no RTT sample", "2 lost")
    raises_at(write(tmp_path, "l.csv", "t,rtt\n0,\n1,\n"), None, "no RTT sample", "2 lost")
    ping = "PING h (1.2.3.4) 56(84) bytes of data.\n--- h ping statistics ---\n3 packets transmitted, 0 received\n"
    raises_at(write(tmp_path, "p.out", ping), None, "no RTT sample", "3 lost")


@pytest.mark.parametrize(
    ("text", "row", "words"),
    [
        ("t,rtt\n0,10\n1,-3\n2,10\n", 3, ("-3", "negative")),
        ("t,rtt\n0,10\n1,10\n2,nan\n", 4, ("nan", "not a finite")),
        ("t,rtt\n0,10\n1,inf\n", 3, ("inf", "not a finite")),
        ("t,rtt\n0,10\n1,75000\n", 3, ("75000", "over 60000")),
        ("t,rtt_s\n0,0.01\n1,61\n", 3, ("61000", "over 60000")),
        ("# c\nt,rtt\n0,10\n1,10\n1,10\n0.5,10\n", 6, ("goes back", "line 5", "equal stamps are allowed")),
        ("t,rtt\n0,10\n1,ten\n", 3, ("'ten'", "not a number", "'rtt'")),
        ("t,rtt\n0,10\nyesterday,10\n", 3, ("'yesterday'", "not a time")),
        ("t,rtt\n0,10\n,10\n", 3, ("not a time",)),
        ("t rtt extra\n0 10 1\n1\n", 3, ("1 fields",)),
        ("0,10\n1,11\n", 1, ("2 columns but no header",)),
        ("t,,rtt\n0,1,2\n", 1, ("column 2", "no name")),
    ],
)
def test_bad_table_rows(tmp_path: Path, text: str, row: int, words: tuple[str, ...]) -> None:
    raises_at(write(tmp_path, "bad.csv", text), row, *words)


def test_bad_files(tmp_path: Path) -> None:
    raises_at(write(tmp_path, "t.csv", "t,extra\n0,1\n"), None, "no RTT column", "t, extra")
    # a failed ping run whose wrapper wrote only its own lines: none of the formats
    raises_at(
        write(tmp_path, "f.out", "Start time: 1716921532987\nEnd time: 1716921533033\n"),
        None,
        "none of the trace formats",
    )
    raises_at(write(tmp_path, "o.csv", "time_s\n0\n1\n"), None, "only a time column")
    raises_at(
        write(tmp_path, "u.csv", "t,rtt(furlongs)\n0,1\n"), None, "not a unit of time", rtt_column="rtt(furlongs)"
    )
    binary = tmp_path / "b.bin"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")
    raises_at(binary, None, "none of the trace formats")
    nul = tmp_path / "nul.csv"
    nul.write_bytes(b"t,rtt\n0,\x001\n")
    raises_at(nul, None, "binary", "none of the trace formats")
    raises_at(tmp_path / "missing.csv", None, "cannot read")
    # JSON
    raises_at(write(tmp_path, "o.json", '{"rtt": [1, 2]}'), None, "JSON dict", "list of RTTs")
    raises_at(write(tmp_path, "s.json", '[1, 2, "3"]'), 3, "item 3", '"3"', "not an RTT")
    raises_at(write(tmp_path, "b.json", "[1, true]"), 2, "item 2")
    raises_at(write(tmp_path, "n.json", "[1, -2]"), 2, "item 2", "negative")
    raises_at(write(tmp_path, "x.json", "[1,\n 2,,]"), 2, "not JSON")
    raises_at(write(tmp_path, "d.json", "[1, 2]"), None, "no columns", rtt_column="rtt")


def test_bad_ping_lines(tmp_path: Path) -> None:
    ok = "64 bytes from h: icmp_seq=1 ttl=56 time=10 ms\n"
    raises_at(
        write(tmp_path, "a.out", "[1.0] " + ok + "[noon] 64 bytes from h: icmp_seq=2 ttl=56 time=10 ms\n"), 2, "[noon]"
    )
    raises_at(write(tmp_path, "b.out", "[1.0] " + ok + ok), 2, "no time stamp")
    stamped = "[1716846790.1] " + ok + "[1716846789.9] " + ok.replace("seq=1", "seq=2")
    raises_at(write(tmp_path, "c.out", stamped), 2, "goes back")
    raises_at(write(tmp_path, "d.out", ok + ok.replace("time=10", "time=70000")), 2, "over 60000")
    raises_at(write(tmp_path, "e.out", ok), None, "no columns", time_column="t")


def test_an_in_memory_trace_is_checked_by_index() -> None:
    with pytest.raises(TraceError, match=r"<trace>: rtt_ms\[2\]: RTT -1 ms is negative") as info:
        RTTTrace(rtt_ms=np.array([1.0, 2.0, -1.0]))
    assert info.value.row == 2
    with pytest.raises(TraceError, match=r"t\[1\]: time 0.0 s goes back from 1.0 s \(t\[0\]\)"):
        RTTTrace(rtt_ms=np.ones(2), t=np.array([1.0, 0.0]))
    with pytest.raises(TraceError, match="absolute=True needs time stamps"):
        RTTTrace(rtt_ms=np.ones(2), absolute=True)
    with pytest.raises(TraceError, match="shape"):
        RTTTrace(rtt_ms=np.ones(2), t=np.zeros(3))
    tr = RTTTrace(rtt_ms=np.ones(3), t=np.array([0.0, 1.0, 1.0]))  # equal stamps are fine
    assert tr.t is not None and not tr.t.flags.writeable


# == 3. summary ======================================================================================
def test_summary_against_order_statistics() -> None:
    rng = np.random.default_rng(3)
    r = np.round(30 + rng.lognormal(3.5, 0.6, size=1001), 1)
    r[::97] *= 8  # spikes
    t = np.cumsum(rng.uniform(0.1, 0.3, size=1001))
    s = RTTTrace(rtt_ms=r, t=t, lost=7).summary()
    o = sorted(r.tolist())  # n = 1001: the quantiles q·(n − 1) fall on order statistics
    med = o[500]
    assert (s.n, s.lost) == (1001, 7)
    assert (s.min_ms, s.median_ms, s.p90_ms, s.p95_ms, s.p99_ms, s.max_ms) == (o[0], med, o[900], o[950], o[990], o[-1])
    assert s.share_over_2x == sum(v > 2 * med for v in o) / 1001
    assert s.share_over_5x == sum(v > 5 * med for v in o) / 1001
    assert s.span_s == t[-1] - t[0]
    steps = sorted((t[1:] - t[:-1]).tolist())
    assert s.step_s == (steps[499] + steps[500]) / 2  # 1000 steps: the mean of the middle two
    assert "1001 RTTs" in str(s) and s.as_dict()["p99_ms"] == o[990]
    # "over" is strictly over: values at exactly 2× and 5× the median (20) do not count
    s = RTTTrace(rtt_ms=np.array([10.0, 40.0, 10.0, 20.0, 100.0, 10.0, 101.0])).summary()
    assert (s.median_ms, s.share_over_2x, s.share_over_5x) == (20.0, 2 / 7, 1 / 7)
    bare = RTTTrace(rtt_ms=r).summary()
    assert bare.span_s is None and bare.step_s is None


# == 4. the model ====================================================================================
TRUE = RTTModel(
    shift_ms=40.0,
    median_ms=80.0,
    sigma=0.3,
    p_spike=0.02,
    spike_ms=240.0,
    spike_scale_ms=150.0,
    spike_shape=0.2,
    max_ms=20_000.0,
    rho=0.8,
    burst=0.7,
    step_s=0.05,
)


def test_fit_recovers_a_known_model() -> None:
    x = TRUE.sample(400_000, np.random.default_rng(1))
    fit = RTTModel.fit(RTTTrace(rtt_ms=x, t=np.arange(x.size) * 0.05))
    assert fit.shift_ms == pytest.approx(40.0, abs=2.0)
    assert fit.median_ms == pytest.approx(80.0, rel=0.01)
    assert fit.sigma == pytest.approx(0.3, rel=0.03)
    # the fit's threshold is 3 × the sample median (about 241.5 here), so a few spikes of the
    # true model (those in [240, 241.5]) fall below it: the share is 2 % less about 1 %
    assert fit.spike_ms == pytest.approx(3 * np.median(x))
    assert fit.p_spike == pytest.approx(0.02, rel=0.08)  # spikes in bursts: fewer independent runs
    assert fit.spike_shape == pytest.approx(0.2, abs=0.05)
    # a GPD over a higher threshold u' keeps its shape, scale σ + ξ·(u' − u)
    assert fit.spike_scale_ms == pytest.approx(150 + 0.2 * (fit.spike_ms - 240), rel=0.08)
    assert fit.max_ms == x.max()
    assert fit.rho == pytest.approx(0.8, abs=0.01)
    assert fit.burst == pytest.approx(0.7, abs=0.03)
    assert fit.step_s == pytest.approx(0.05)


def test_fit_without_spikes_or_times_and_with_few_spikes() -> None:
    rng = np.random.default_rng(2)
    x = 10 + np.exp(np.log(20) + 0.25 * rng.standard_normal(50_000))
    fit = RTTModel.fit(RTTTrace(rtt_ms=x))
    assert fit.p_spike < 1e-3 and fit.rho == pytest.approx(0.0, abs=0.02) and fit.step_s is None
    assert fit.shift_ms == pytest.approx(10, abs=1.0) and fit.sigma == pytest.approx(0.25, rel=0.03)
    few = np.concatenate([x[:1000], [200.0, 300.0, 400.0]])  # 3 spikes: no shape from them
    fit = RTTModel.fit(RTTTrace(rtt_ms=few))
    assert fit.p_spike == 3 / 1003 and fit.spike_shape == 0.0
    assert fit.spike_scale_ms == pytest.approx(np.mean([200.0, 300.0, 400.0]) - fit.spike_ms)
    ints = np.round(x[:2000])
    ints[:3] = 0.0  # an integer-ms log where a few round trips read 0 ms
    fit = RTTModel.fit(RTTTrace(rtt_ms=ints))
    assert fit.median_ms == pytest.approx(np.median(ints), rel=0.03)
    assert 0 <= fit.shift_ms < 0.5 * ints[ints > 0].min()  # below the half-step the zeros are read as
    with pytest.raises(TraceError, match="19 samples.*at least 20"):
        RTTModel.fit(RTTTrace(rtt_ms=x[:19], source="small.csv"))
    with pytest.raises(TraceError, match="distinct values"):
        RTTModel.fit(RTTTrace(rtt_ms=np.full(100, 30.0)))


def test_sampling_follows_the_quantile_function() -> None:
    independent = replace(TRUE, rho=0.0, burst=None)  # the marginal does not depend on them; the tail estimate does
    x = independent.sample(400_000, np.random.default_rng(4))
    q = np.array([0.01, 0.1, 0.5, 0.9, 0.97, 0.99, 0.999])
    # tolerances of about 3 standard errors (from 20 seeds: 0.9 % at 0.99, 2.1 % at 0.999)
    np.testing.assert_allclose(np.quantile(x, q[:-1]), TRUE.quantile(q[:-1]), rtol=0.025)
    assert np.quantile(x, q[-1]) == pytest.approx(float(TRUE.quantile(q[-1])), rel=0.06)
    assert np.mean(x > 240.0) == pytest.approx(0.02, abs=0.001)  # exactly p above the threshold
    assert x.min() > 40.0 and x.max() <= 20_000.0
    # by hand: the body median, and the first spike quantile is the threshold
    # by hand: P(body ≤ u) = Φ((ln(240 − 40) − ln(80 − 40))/0.3); the body's quantile at v is
    # shift + exp(mu + sigma·Φ⁻¹(v/(1 − p)·P(body ≤ u))), the spikes' first one the threshold
    fb = 0.5 * math.erfc(-(math.log(200.0) - math.log(40.0)) / 0.3 / math.sqrt(2))
    v = 0.49
    assert float(TRUE.quantile(v)) == pytest.approx(40 + 40 * math.exp(0.3 * ndtri(v / 0.98 * fb)), rel=1e-12)
    assert float(TRUE.quantile(0.98)) == pytest.approx(240.0, rel=1e-9)
    assert float(TRUE.quantile(1.0)) == 20_000.0
    # GPD excess at v = 0.99: w = 0.5; P(Y > y) = S_c + (1 − S_c)(1 − w)
    sc = (1 + 0.2 * (20_000 - 240) / 150) ** (-1 / 0.2)
    tail = sc + (1 - sc) * 0.5
    assert float(TRUE.quantile(0.99)) == pytest.approx(240 + 150 / 0.2 * (tail**-0.2 - 1), rel=1e-9)


def test_samples_are_correlated_as_rho_says() -> None:
    m = RTTModel(shift_ms=20.0, median_ms=60.0, sigma=0.4, rho=0.9)
    x = m.sample(100_000, np.random.default_rng(5))
    ln = np.log(x - 20.0)  # without spikes: exactly an AR(1) of ln(rtt − shift)
    assert np.corrcoef(ln[:-1], ln[1:])[0, 1] == pytest.approx(0.9, abs=0.01)
    assert np.corrcoef(ln[:-2], ln[2:])[0, 1] == pytest.approx(0.81, abs=0.015)
    assert ln.std() == pytest.approx(0.4, rel=0.05)
    y = RTTModel(shift_ms=20.0, median_ms=60.0, sigma=0.4).sample(100_000, np.random.default_rng(5))
    assert abs(np.corrcoef(y[:-1], y[1:])[0, 1]) < 0.02
    np.testing.assert_array_equal(m.sample(50, np.random.default_rng(9)), m.sample(50, np.random.default_rng(9)))
    assert m.sample(0, np.random.default_rng(0)).shape == (0,)
    with pytest.raises(ValueError, match="count"):
        m.sample(-1, np.random.default_rng(0))


def test_spikes_come_in_bursts() -> None:
    m = replace(TRUE, rho=0.0)
    x = m.sample(300_000, np.random.default_rng(12))
    s = x > 240.0
    assert s.mean() == pytest.approx(0.02, rel=0.08)
    assert s[1:][s[:-1]].mean() == pytest.approx(0.7, abs=0.02)  # P(spike follows spike)
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], s.astype(int), [0]]))))[::2]
    assert runs.mean() == pytest.approx(1 / (1 - 0.7), rel=0.05)  # geometric run lengths
    y = replace(TRUE, rho=0.0, burst=None).sample(300_000, np.random.default_rng(12)) > 240.0
    assert y[1:][y[:-1]].mean() == pytest.approx(0.02, abs=0.01)  # memoryless: a spike says nothing


def test_the_series_is_stationary_from_its_first_sample() -> None:
    # g_0 ~ N(0, 1): the first value has the model's marginal, not a narrower one
    m = RTTModel(shift_ms=20.0, median_ms=60.0, sigma=0.4, rho=0.9)
    first = np.array([m.sample(3, np.random.default_rng(k))[0] for k in range(4000)])
    assert np.log(first - 20.0).std() == pytest.approx(0.4, rel=0.05)
    # and the first state is a spike with probability p, whatever burst says of the ones after
    m = RTTModel(median_ms=60.0, sigma=0.4, p_spike=0.3, burst=0.8)
    first = np.array([m.sample(2, np.random.default_rng(k))[0] for k in range(4000)])
    assert np.mean(first > m.spike_ms) == pytest.approx(0.3, abs=0.025)


def test_rho_is_not_read_across_gaps() -> None:
    # 1500 runs of 2 correlated samples 0.2 s apart, 100 s between runs (independent there): the
    # lag-1 correlation is that inside the runs
    m = RTTModel(shift_ms=20.0, median_ms=60.0, sigma=0.4, rho=0.9)
    rng = np.random.default_rng(11)
    x = np.concatenate([m.sample(2, rng) for _ in range(1500)])
    t = np.repeat(np.arange(1500) * 100.0, 2) + np.tile([0.0, 0.2], 1500)
    fit = RTTModel.fit(RTTTrace(rtt_ms=x, t=t))
    assert fit.step_s == pytest.approx(0.2) and fit.rho == pytest.approx(0.9, abs=0.03)


def test_spec_strings_round_trip() -> None:
    assert RTTModel.from_string(TRUE.to_string()) == TRUE
    x = TRUE.sample(5000, np.random.default_rng(6))
    fit = RTTModel.fit(RTTTrace(rtt_ms=x, t=np.arange(x.size) * 0.05))
    assert RTTModel.from_string(fit.to_string()) == fit
    back = RTTModel.from_string(fit.describe())
    for f in ("shift_ms", "median_ms", "sigma", "p_spike", "spike_ms", "spike_scale_ms", "max_ms", "step_s"):
        assert getattr(back, f) == pytest.approx(getattr(fit, f), rel=1e-3), f
    assert "\n" not in fit.describe() and fit.describe().startswith("lognormal:shift=")
    m = RTTModel.from_string(" lognormal: median=80 , sigma=0.3 ")
    want = (0.0, 0.0, 240.0, 240.0, 0.0, 0.0, None)
    assert (m.shift_ms, m.p_spike, m.spike_ms, m.spike_scale_ms, m.rho, m.burst, m.step_s) == want
    assert RTTModel.from_string("lognormal:median=80,sigma=0.3,p_spike=0.1").burst == 0.1  # memoryless


def test_spike_median_sets_the_scale() -> None:
    m = RTTModel.from_string("lognormal:shift=40,median=80,sigma=0.3,p_spike=0.5,spike_median=400,spike_shape=0.25")
    # the GPD's median excess σ(2^ξ − 1)/ξ is 400 − 240
    assert m.spike_scale_ms == pytest.approx(160 * 0.25 / (2**0.25 - 1))
    x = m.sample(200_000, np.random.default_rng(7))
    assert np.median(x[x > 240]) == pytest.approx(400, rel=0.02)
    e = RTTModel.from_string("lognormal:median=80,sigma=0.3,p_spike=0.1,spike_median=340")
    assert e.spike_scale_ms == pytest.approx(100 / math.log(2))


@pytest.mark.parametrize(
    ("spec", "words"),
    [
        ("gamma:median=80,sigma=0.3", ("must start with 'lognormal:'",)),
        ("median=80,sigma=0.3", ("must start with",)),
        ("lognormal:median=80", ("needs sigma",)),
        ("lognormal:sigma=0.3,shift=3", ("needs median",)),
        ("lognormal:median=80,sigma=0.3,mean=3", ("unknown key 'mean'", "valid: shift, median")),
        ("lognormal:median=80,sigma=0.3,sigma=0.4", ("'sigma' is given twice",)),
        ("lognormal:median=80,sigma", ("'sigma' needs a value",)),
        ("lognormal:median=eighty,sigma=0.3", ("median = 'eighty' is not a number",)),
        ("lognormal:median=80,sigma=0", ("sigma = 0.0", "(0, 5]")),
        ("lognormal:median=30,sigma=0.3,shift=40", ("median_ms = 30.0",)),
        ("lognormal:median=80,sigma=0.3,p_spike=1", ("p_spike = 1.0", "[0, 1)")),
        ("lognormal:median=80,sigma=0.3,spike_ms=50", ("spike_ms = 50.0",)),
        ("lognormal:median=80,sigma=0.3,max=90000", ("max_ms = 90000.0",)),
        ("lognormal:median=80,sigma=0.3,rho=1", ("rho = 1.0",)),
        ("lognormal:median=80,sigma=0.3,p_spike=0.1,burst=1", ("burst = 1.0",)),
        ("lognormal:median=80,sigma=0.3,p_spike=0.8,burst=0.5", ("burst = 0.5 is too small", "burst >= 0.75")),
        ("lognormal:median=80,sigma=0.3,step=-1", ("step_s = -1.0",)),
        ("lognormal:median=80,sigma=0.3,spike_median=200", ("spike_median = 200", "threshold")),
        ("lognormal:median=80,sigma=0.3,spike_median=400,spike_scale=9", ("not both",)),
        ("lognormal:median=80,sigma=nan", ("sigma = nan",)),
    ],
)
def test_bad_specs_name_the_key(spec: str, words: tuple[str, ...]) -> None:
    with pytest.raises(ValueError) as info:
        RTTModel.from_string(spec)
    msg = str(info.value)
    assert msg.startswith(f"RTT model {spec!r}: ") and "\n" not in msg, msg
    for w in words:
        assert w in msg, msg


# == 5. alignment ====================================================================================
HOLD_T = np.array([0.0, 0.1, 0.25, 0.25, 0.4])  # equal stamps at 0.25: the later one is the latest
HOLD_R = np.array([10.0, 20.0, 30.0, 35.0, 40.0])  # median step 0.15 s (0.1, 0.15, 0, 0.15)


def test_wallclock_holds_the_latest_sample() -> None:
    tr = RTTTrace(rtt_ms=HOLD_R, t=T0 + HOLD_T, absolute=True, source="w.csv")
    frames = np.array([0.0, 0.05, 0.1, 0.2, 0.25, 0.3, 0.4, 0.5, 0.55])
    want_ms = [10, 10, 20, 20, 35, 35, 40, 40, 40]  # written out: the latest sample at or before each
    d = delays_for_session(tr, frames, seed=0, session_index=0, start_time=T0, mode="wallclock")
    np.testing.assert_allclose(d, np.array(want_ms) / 1000, rtol=1e-12)
    half = delays_for_session(tr, frames, seed=0, session_index=0, start_time=T0, mode=Alignment.WALLCLOCK, share=0.5)
    np.testing.assert_allclose(half, np.array(want_ms) / 2000, rtol=1e-12)
    # a session starting later in the trace: frame times are start_time + t
    d = delays_for_session(tr, np.array([0.0, 0.1]), seed=0, session_index=0, start_time=T0 + 0.2, mode="wallclock")
    np.testing.assert_allclose(d, [0.020, 0.035], rtol=1e-12)


def test_wallclock_refusals() -> None:
    tr = RTTTrace(rtt_ms=HOLD_R, t=T0 + HOLD_T, absolute=True, source="w.csv")
    kw = {"seed": 0, "session_index": 0, "mode": "wallclock"}
    with pytest.raises(TraceError, match=r"^w.csv: covers .* UTC but the session runs .*whole session$"):
        delays_for_session(tr, np.array([0.0, 0.6]), start_time=T0, **kw)  # past the last + one step
    with pytest.raises(TraceError, match="covers"):
        delays_for_session(tr, np.array([0.0, 0.1]), start_time=T0 - 0.01, **kw)  # before the first
    with pytest.raises(ValueError, match="start_time"):
        delays_for_session(tr, np.array([0.0]), **kw)
    rel = RTTTrace(rtt_ms=HOLD_R, t=HOLD_T, source="rel.csv")
    with pytest.raises(TraceError, match=r"^rel.csv: has only relative times; wall-clock alignment needs Unix"):
        delays_for_session(rel, np.array([0.0]), start_time=T0, **kw)
    bare = RTTTrace(rtt_ms=HOLD_R, source="bare.json")
    with pytest.raises(TraceError, match=r"^bare.json: has no times"):
        delays_for_session(bare, np.array([0.0]), start_time=T0, **kw)
    with pytest.raises(ValueError, match="a model has no clock"):
        delays_for_session(TRUE, np.array([0.0]), start_time=T0, **kw)
    # a gap of more than MAX_HOLD_STEPS median steps is not held over
    t = T0 + np.concatenate([np.arange(20) * 0.1, [10.0, 10.1]])
    gappy = RTTTrace(rtt_ms=np.ones(22), t=t, absolute=True, source="g.csv")
    frames = np.arange(0, 10.1, 0.5)
    with pytest.raises(TraceError, match=r"no measurement in the 1.1 s before frame 6"):
        delays_for_session(gappy, frames, start_time=T0, **kw)
    assert MAX_HOLD_STEPS == 10


def test_cycle_offsets_are_fixed_by_seed_and_session() -> None:
    tr = RTTTrace(rtt_ms=np.arange(1.0, 101.0), t=np.arange(100) * 0.2)  # RTT k + 1 from 0.2·k s
    frames = np.arange(300) / 30.0  # 10 s at 30 fps
    runs = {i: delays_for_session(tr, frames, seed=7, session_index=i) for i in range(6)}
    for i, d in runs.items():
        np.testing.assert_array_equal(d, delays_for_session(tr, frames, seed=7, session_index=i))
    firsts = {float(d[0]) for d in runs.values()}
    assert len(firsts) == 6  # a different offset in every session
    assert not np.array_equal(runs[0], delays_for_session(tr, frames, seed=8, session_index=0))
    # each is the trace held and read on from an offset in [0, 20 s): the documented draw
    o = np.random.default_rng([7, 3]).uniform(0.0, 20.0)
    want = [(math.floor(((o + f) % 20.0) / 0.2 + 1e-9) + 1) / 1000 for f in frames]
    np.testing.assert_allclose(runs[3], want, rtol=1e-12)


def test_cycle_holds_and_wraps() -> None:
    tr = RTTTrace(rtt_ms=HOLD_R, t=HOLD_T)  # period 0.4 + 0.15 = 0.55 s
    frames = np.arange(0, 3.3, 0.05)  # 11 frames per period
    d = 1000 * delays_for_session(tr, frames, seed=1, session_index=2)
    assert set(np.round(d, 9)) <= {10.0, 20.0, 35.0, 40.0}  # 30 is never the latest: 35 shares its stamp
    np.testing.assert_allclose(d[11:], d[:-11], rtol=1e-12)  # it repeats every period
    # within a period, the order of the trace: each value held, then the next (cyclically)
    seq = [v for k, v in enumerate(d[:22]) if k == 0 or v != d[k - 1]]
    nxt = {10.0: 20.0, 20.0: 35.0, 35.0: 40.0, 40.0: 10.0}
    assert all(nxt[a] == b for a, b in zip(seq, seq[1:]))


def test_cycle_joins_runs_across_a_gap() -> None:
    # two runs of 5 samples, 0.2 s apart, with 100 s between them: cycled as one 2-s loop
    t = np.concatenate([np.arange(5) * 0.2, 100 + np.arange(5) * 0.2])
    tr = RTTTrace(rtt_ms=np.arange(10.0, 20.0), t=t)
    frames = np.arange(0, 8, 0.1)
    d = delays_for_session(tr, frames, seed=0, session_index=0)
    np.testing.assert_allclose(d[20:], d[:-20], rtol=1e-12)  # period 10 × 0.2 s = 2 s, not 101 s
    assert len(set(d.tolist())) == 10


def test_cycle_of_a_bare_sample_is_one_per_frame() -> None:
    tr = RTTTrace(rtt_ms=np.array([10.0, 20.0, 30.0, 40.0, 50.0]))
    d = 1000 * delays_for_session(tr, np.arange(12) / 30, seed=3, session_index=0)
    k = int(np.flatnonzero(tr.rtt_ms == d[0])[0])
    np.testing.assert_allclose(d, tr.rtt_ms[(k + np.arange(12)) % 5], rtol=1e-12)
    starts = {float(delays_for_session(tr, [0.0], seed=3, session_index=i)[0]) for i in range(20)}
    assert len(starts) > 1


def test_a_single_sample_trace_is_constant() -> None:
    tr = RTTTrace(rtt_ms=np.array([70.0]), t=np.array([5.0]))
    np.testing.assert_array_equal(delays_for_session(tr, np.arange(4) / 30, seed=0, session_index=0), 0.07)


def test_a_model_draws_a_series_per_session_held_between_steps() -> None:
    m = RTTModel(shift_ms=20.0, median_ms=60.0, sigma=0.4, rho=0.5, step_s=0.1)
    frames = np.arange(60) / 20.0  # 20 fps: two frames per model step
    d = delays_for_session(m, frames, seed=4, session_index=1)
    np.testing.assert_array_equal(d[0::2], d[1::2])  # held between the model's samples
    np.testing.assert_array_equal(d, delays_for_session(m, frames, seed=4, session_index=1))
    assert not np.array_equal(d, delays_for_session(m, frames, seed=4, session_index=2))
    # the series is the model's sample from the documented generator
    want = m.sample(30, np.random.default_rng([4, 1])) / 1000
    np.testing.assert_allclose(d[0::2], want, rtol=1e-12)
    per_frame = RTTModel(median_ms=60.0, sigma=0.4)  # no step: one sample per frame
    d = delays_for_session(per_frame, frames, seed=4, session_index=1, share=0.5)
    np.testing.assert_allclose(d, per_frame.sample(60, np.random.default_rng([4, 1])) / 2000, rtol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"share": 0.0}, "share"),
        ({"share": 1.5}, "share"),
        ({"share": float("nan")}, "share"),
        ({"seed": -1}, "seed"),
        ({"session_index": 1.5}, "session_index"),
        ({"mode": "nearest"}, "mode must be one of 'cycle', 'wallclock'"),
    ],
)
def test_bad_alignment_arguments(kwargs: dict, words: str) -> None:
    args = {"seed": 0, "session_index": 0, **kwargs}
    with pytest.raises(ValueError, match=words):
        delays_for_session(RTTTrace(rtt_ms=HOLD_R), np.arange(3) / 30, **args)
    with pytest.raises(ValueError, match="non-decreasing"):
        delays_for_session(RTTTrace(rtt_ms=HOLD_R), np.array([0.0, 1.0, 0.5]), seed=0, session_index=0)


def test_from_a_file_to_delays(tmp_path: Path) -> None:
    p = write(tmp_path, "trace.csv", "t_unix_s,rtt_ms\n" + "".join(f"{T0 + k:.1f},{80 + k}\n" for k in range(10)))
    tr = read_rtt_trace(p)
    d = delays_for_session(tr, np.array([0.0, 0.5, 1.0, 2.5]), seed=0, session_index=0, start_time=T0, mode="wallclock")
    np.testing.assert_allclose(d, [0.080, 0.080, 0.081, 0.082], rtol=1e-12)


# == 6. delayed targets ==============================================================================
def test_delayed_targets_by_hand() -> None:
    t = np.array([0.0, 0.25, 0.5, 0.75, 1.0, 1.25])
    psi = np.array([0.0, 1.0, 2.0, np.nan, 4.0, 6.0])
    h = np.array([0.125, 0.25, 0.375, 0.0625, 0.125, 0.0])
    # n=0: τ 0.125, half way 0 → 1: 0.5 · n=1: τ 0.5 = frame 2: 2 (its neighbour frame 3 NaN does
    # not matter) · n=2: τ 0.875, between NaN and 4: NaN · n=3: τ 0.8125: NaN · n=4: τ 1.125, half
    # way 4 → 6: 5 · n=5: τ = the last frame: 6
    np.testing.assert_array_equal(delayed_targets(t, psi, h), [0.5, 2.0, np.nan, np.nan, 5.0, 6.0])
    # n=0: τ 0.1875 (3/4 of 0 → 1): 0.75 · n=1: NaN horizon · n=2: τ 0.625, between 2 and NaN · n=4:
    # τ 1.375, past the last frame · n=5: τ 1.25 + 1e-12, within the snap of the last frame
    h = np.array([0.1875, np.nan, 0.125, 0.0, 0.375, 1e-12])
    np.testing.assert_array_equal(delayed_targets(t, psi, h), [0.75, np.nan, np.nan, np.nan, np.nan, 6.0])
    # an uneven clock: n=0 τ 2, half way 10 → 30: 20; n=1 τ 1.5, a quarter of the way: 15
    np.testing.assert_array_equal(
        delayed_targets([0.0, 1.0, 3.0], [0.0, 10.0, 30.0], [2.0, 0.5, 0.0]), [20.0, 15.0, 30.0]
    )
    # a scalar horizon; one frame
    np.testing.assert_array_equal(delayed_targets(t, psi, 0.25), [1.0, 2.0, np.nan, 4.0, 6.0, np.nan])
    np.testing.assert_array_equal(delayed_targets([2.0], [7.0], [0.0]), [7.0])
    np.testing.assert_array_equal(delayed_targets([2.0], [7.0], [0.1]), [np.nan])


def test_scored_mask_delay_by_hand() -> None:
    t = np.arange(8) * 0.5
    psi = np.array([0.0, 1, 2, np.nan, 4, 5, 6, 7])
    vis = np.array([np.nan, np.nan, 2, 3, 4, np.nan, 6, 7])
    h = np.array([0.25, 0.25, 0.25, 0.5, 0.25, 0.5, 0.75, 0.0])
    # W = 2: n ≥ 1 · vis seen from n = 2 · targets: n=2 between 2 and NaN: no; n=3 frame 4: yes;
    # n=4 between 4 and 5: yes; n=5 frame 6: yes; n=6 past the end: no; n=7 frame 7: yes
    np.testing.assert_array_equal(
        scored_mask_delay(psi, vis, 2, t, h), [False, False, False, True, True, True, False, True]
    )
    with pytest.raises(ValueError, match="frames"):
        scored_mask_delay(psi, vis[:5], 2, t, h)
    with pytest.raises(ValueError, match="window"):
        scored_mask_delay(psi, vis, 0, t, h)


@pytest.mark.parametrize(
    ("t", "psi", "h", "words"),
    [
        ([0.0, 1.0], [0.0, 1.0], [-0.1, 0.0], ">= 0"),
        ([0.0, 1.0], [0.0, 1.0], [np.inf, 0.0], "finite"),
        ([0.0, 1.0], [0.0, 1.0], [0.0, 0.0, 0.0], "horizon_s has shape"),
        ([0.0, 1.0], [0.0], [0.0, 0.0], "psi has shape"),
        ([0.0, 0.0], [0.0, 1.0], [0.0, 0.0], "strictly increasing"),
        ([], [], [], "N >= 1"),
    ],
)
def test_delayed_targets_refuse_bad_arguments(t: list, psi: list, h: list, words: str) -> None:
    with pytest.raises(ValueError, match=words):
        delayed_targets(t, psi, h)


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 80),
    m=st.integers(0, 15),
    window=st.integers(1, 20),
    fps=st.sampled_from([30.0, 29.97, 60.0, 25.0, 7.3, 1000.0 / 33.0]),
    t0=st.sampled_from([0.0, 1234.5678, 30_000.0]),
    by_division=st.booleans(),
    p_nan=st.floats(0.0, 0.6),
)
def test_a_constant_horizon_is_the_fixed_lookahead(seed, n, m, window, fps, t0, by_division, p_nan) -> None:
    rng = np.random.default_rng(seed)
    t = t0 + (np.arange(n) / fps if by_division else np.arange(n) * (1.0 / fps))
    psi = np.where(rng.random(n) < p_nan, np.nan, rng.normal(size=n))
    z = np.where(rng.random((n, 2)) < p_nan, np.nan, rng.normal(size=(n, 2)))
    h = m / fps
    np.testing.assert_array_equal(delayed_targets(t, psi, h), aligned_targets(psi, m))  # NaN where NaN
    np.testing.assert_array_equal(delayed_targets(t, psi, np.full(n, h)), aligned_targets(psi, m))
    np.testing.assert_array_equal(scored_mask_delay(psi, z, window, t, h), scored_mask(psi, z, window, m))


def test_delays_become_targets() -> None:
    # the whole path: a trace's delays at 30 fps as horizons; a round trip of exactly 2 frames
    # is the fixed lookahead m = 2
    fps = 30.0
    t = np.arange(90) / fps
    psi = np.sin(t)
    tr = RTTTrace(rtt_ms=np.full(10, 2000.0 / fps), t=np.arange(10) * 0.2)
    d = delays_for_session(tr, t, seed=0, session_index=0)
    np.testing.assert_array_equal(delayed_targets(t, psi, d), aligned_targets(psi, 2))
    assert MAX_RTT_MS == 60_000.0


def test_a_trace_error_survives_pickling(tmp_path) -> None:
    """Raised in a worker process (a Dask or process-pool task), it must reach the caller whole."""
    import pickle

    f = tmp_path / "bad.csv"
    f.write_text("t,rtt_ms\n0,80\n0.1,-5\n")
    with pytest.raises(TraceError) as info:
        read_rtt_trace(f)
    back = pickle.loads(pickle.dumps(info.value))
    assert type(back) is TraceError and str(back) == str(info.value)
    assert back.file == str(f) and back.row == 3
