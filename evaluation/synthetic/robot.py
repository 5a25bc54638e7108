"""The link and the robot: glove packets cross a delayed, jittery 4G link; the Allegro's joint
controllers follow the newest command that has arrived with a first-order lag.

Every simulation step sends one packet (the glove's measured readings turned into Allegro
commands by the world's correspondence). Packet k leaves at t_k and arrives at
t_k + d + j_k: d is the session's round-trip delay (the paper measured 76–100 ms over 4G) and
j_k a correlated jitter, so packets may arrive out of order; the robot keeps the newest one
(highest k) that has arrived, and holds its first command until then. Each joint then follows
its command through τ·q̇ = q_cmd − q (τ of tens of ms, a little different per joint), and the
encoders report it with a little noise, within the joint limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from evaluation.synthetic.config import LinkConfig, RobotConfig
from evaluation.synthetic.signals import first_order_lag, ou_process

__all__ = ["LinkDraw", "arrived_index", "draw_link", "robot_response"]


@dataclass(frozen=True)
class LinkDraw:
    """One session's link: base delay and per-packet delays.

    Attributes
    ----------
    delay_s : float
        The session's round-trip delay d, s.
    packet_delay_s : ndarray, shape (n,)
        d + jitter of each packet, s (never below 1 ms).
    """

    delay_s: float
    packet_delay_s: NDArray[np.float64]


def draw_link(cfg: LinkConfig, n: int, dt: float, rng: np.random.Generator) -> LinkDraw:
    """Draw a session's delay and the delay of each of its ``n`` packets (one per ``dt``)."""
    d = float(rng.uniform(*cfg.delay_ms)) / 1000.0
    jitter = ou_process(n, dt, cfg.jitter_tau_s, cfg.jitter_ms / 1000.0, rng)[:, 0]
    return LinkDraw(delay_s=d, packet_delay_s=np.maximum(d + jitter, 1e-3))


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
