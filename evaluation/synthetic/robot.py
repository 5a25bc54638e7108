"""The link and the robot: glove packets cross a delayed, jittery 4G link; the Allegro's joint
controllers follow the newest command that has arrived with a first-order lag.

Every simulation step sends one packet (the glove's measured readings turned into Allegro
commands by the world's correspondence). Packet k leaves at t_k and arrives at
t_k + d + j_k: d is the session's round-trip delay (the paper measured 76–100 ms over 4G) and
j_k a correlated jitter, so packets may arrive out of order; the robot keeps the newest one
(highest k) that has arrived, and holds its first command until then. Each joint then follows
its command through τ·q̇ = q_cmd − q (τ of tens of ms, a little different per joint), and the
encoders report it with a little noise, within the joint limits.

With ``LinkConfig.rtt`` set, packet k's delay d + j_k is replaced by D_k, the round trip that a
measured RTT trace or an RTT model (``evaluation.delay``) gives at t_k: the trace cycled over
the session from a random offset (zero-order hold between its samples) or a fresh series of
the model per session, through ``evaluation.delay.delays_for_session`` with share 1. Spikes and
bursts of the trace or model then reach the robot as they would over the measured link; the
rest of the chain is unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from evaluation.delay import RTTModel, RTTTrace, delays_for_session, read_rtt_trace
from evaluation.synthetic.config import LinkConfig, RobotConfig
from evaluation.synthetic.signals import first_order_lag, ou_process

__all__ = ["LinkDraw", "LinkSource", "arrived_index", "draw_link", "link_source", "robot_response"]

#: Where the packet delays of a link with ``LinkConfig.rtt`` set come from.
LinkSource = RTTTrace | RTTModel


@dataclass(frozen=True)
class LinkDraw:
    """One session's link: base delay and per-packet delays.

    Attributes
    ----------
    delay_s : float
        The session's round-trip delay d, s. With ``LinkConfig.rtt`` set: the median of the
        packet delays.
    packet_delay_s : ndarray, shape (n,)
        Round-trip delay of each packet, s: d + jitter (never below 1 ms), or with
        ``LinkConfig.rtt`` set the trace's or model's RTT at the packet's time, as it is.
    """

    delay_s: float
    packet_delay_s: NDArray[np.float64]


def link_source(cfg: LinkConfig) -> LinkSource | None:
    """The RTT trace or model of ``cfg.rtt`` (a trace file is read now); None for ``""``.

    Raises
    ------
    evaluation.delay.TraceError
        A trace file that is missing or cannot be used; its one-line message names the file
        and, where there is one, the line.
    """
    if not cfg.rtt:
        return None
    if cfg.rtt_is_model:
        return RTTModel.from_string(cfg.rtt)  # checked by LinkConfig already
    return read_rtt_trace(cfg.rtt)


def draw_link(
    cfg: LinkConfig,
    n: int,
    dt: float,
    rng: np.random.Generator,
    source: LinkSource | None = None,
) -> LinkDraw:
    """Draw a session's delay and the delay of each of its ``n`` packets (one per ``dt``).

    With ``cfg.rtt == ""``: d uniform in ``cfg.delay_ms``, plus an Ornstein–Uhlenbeck jitter
    (``jitter_ms``, ``jitter_tau_s``) per packet. Otherwise one integer seed is drawn from
    ``rng`` and the packet delays are ``delays_for_session(source, k·dt, seed=seed,
    session_index=0)`` (share 1: the whole round trip; the trace cycled from a random offset,
    or a fresh series of the model); ``delay_ms`` and the jitter are not used, and d is the
    median of the packet delays.

    Parameters
    ----------
    cfg : LinkConfig
    n : int
        Packets, one per simulation step.
    dt : float
        The simulation step, s.
    rng : numpy.random.Generator
        The session's link stream. With ``rtt == ""`` it draws exactly what it drew before
        ``rtt`` existed, so the default world is unchanged.
    source : RTTTrace or RTTModel, optional
        ``link_source(cfg)``, already loaded (a world reads a trace file once, not per
        session); read from ``cfg.rtt`` when not given. Ignored with ``rtt == ""``.

    Returns
    -------
    LinkDraw
    """
    if not cfg.rtt:
        d = float(rng.uniform(*cfg.delay_ms)) / 1000.0
        jitter = ou_process(n, dt, cfg.jitter_tau_s, cfg.jitter_ms / 1000.0, rng)[:, 0]
        return LinkDraw(delay_s=d, packet_delay_s=np.maximum(d + jitter, 1e-3))
    if source is None:
        source = link_source(cfg)
    assert source is not None  # rtt is set
    seed = int(rng.integers(np.iinfo(np.int64).max))
    packet = delays_for_session(source, np.arange(n) * dt, seed=seed, session_index=0, share=1.0)
    return LinkDraw(delay_s=float(np.median(packet)), packet_delay_s=packet)


def arrived_index(t: NDArray[np.float64], packet_delay_s: NDArray[np.float64]) -> NDArray[np.intp]:
    """For each time t[n], the index of the newest packet that has arrived (0 before any has).

    Packet k is sent at t[k] and arrives at t[k] + packet_delay_s[k].
    """
    arrival = t + packet_delay_s  # (n,)
    order = np.argsort(arrival, kind="stable")
    newest = np.maximum.accumulate(order)  # newest packet among the first m arrivals
    m = np.searchsorted(arrival[order], t, side="right")  # arrivals at or before t[n]
    return np.where(m > 0, newest[np.maximum(m - 1, 0)], 0)


def robot_response(
    cfg: RobotConfig,
    command: NDArray[np.float64],
    t: NDArray[np.float64],
    packet_delay_s: NDArray[np.float64],
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
    rng: np.random.Generator,
) -> NDArray[np.float64]:
    """The Allegro's true joint angles over a session (no encoder noise yet).

    Parameters
    ----------
    cfg : RobotConfig
    command : ndarray, shape (n, 16)
        The command carried by the packet sent at each simulation step, rad.
    t : ndarray, shape (n,)
        Simulation times, s (uniform step).
    packet_delay_s : ndarray, shape (n,)
        Delay of each packet, s.
    lower, upper : ndarray, shape (16,)
        Joint limits, rad.
    rng : numpy.random.Generator
        Draws the per-joint lags.

    Returns
    -------
    ndarray, shape (n, 16)
        rad, within the limits.
    """
    dt = float(t[1] - t[0])
    held = command[arrived_index(t, packet_delay_s)]  # (n, 16): what the controllers track
    tau = cfg.time_constant_s * (1.0 + cfg.time_constant_spread * rng.uniform(-1, 1, size=16))
    return np.clip(first_order_lag(held, dt, tau), lower, upper)
