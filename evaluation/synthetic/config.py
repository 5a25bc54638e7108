"""Every parameter of the synthetic teleoperation world, in frozen dataclasses.

One dataclass per component, each default commented, each validated in ``__post_init__``. The
whole ``WorldConfig`` is written into the ``dataset.json`` of every dataset the world makes
(``config_to_dict``), so a dataset says exactly how it was made; with the seed it is enough to
make it again, byte for byte.

Units: rad and s unless a field name says otherwise (``_deg``, ``_ms``, ``_m``, ``_px``).

Two named worlds (``WorldConfig.scenario``, ``teleop-intent simulate --scenario``):

``default`` — ``WorldConfig()``: the paper's setting. 30 fps (240 Hz inside), the three operator
styles (``DEFAULT_STYLES``: minimum-jerk moves, overshoots, corrections), a 40 ms robot lag and
30–55 ms contact compliance, a 30 ms exposure, occlusions about once in 12 s; no gross marker
errors (``CameraConfig.marker_error_fraction`` 0) and no glare bursts (``dropout_fraction`` 0).

``stress`` — the world on which the classical filters fall apart (issue 14): made to match
sessions from an outside vision-only generator (60 fps, heavy-tailed marker noise, dropouts in
bursts up to 0.5 s, quick moves that stop dead, holds) on which persistence scored 3.8° at
m = 1 and KalmanCV, IMM and KalmanCA skills of −1.7, −2.3 and −6.0. It changes the default
world here, and nowhere else:

* ``fps`` 60 (``sim_rate_hz`` stays 240: 4 steps a frame); ``camera.exposure_s`` 0.008 (a
  30 ms exposure would not fit in a frame);
* operator: one style, ``STRESS_STYLE`` (``abrupt``): speed 2.5 (a 60° move in ~0.45 s; ψ's
  speed passes 250°/s in 1 % of the frames), the full range, ``dead_stop_prob`` 0.8 (four
  moves in five speed up smoothly over ``dead_stop_ramp`` 0.6 of their time and stop dead at
  the goal), no overshoot, corrections in 20 % of the dwells, 0.1° tremor, dwells × 0.8
  (0.5–2 s holds); ``hold_drift_deg`` 0.3;
* a stiff chain, so that the object stops when the hand does: ``robot.time_constant_s`` 0.008,
  every object's ``compliance_tau_s`` 0.006; and a still grip (``glove.task_synergy_std`` ×
  0.2, ``independent_std`` 0.01), whose default roughness the lags no longer smooth;
* heavy-tailed ψ_vis: ``camera.marker_error_fraction`` 0.15 of the frames misread by ±3–10°
  (``marker_error_deg``, uniform) on top of the frames' own ~0.2° — a contaminated Gaussian,
  kurtosis ≈ 9;
* bursty dropouts: ``camera.dropout_fraction`` 0.10 of the frames hidden by glare, in bursts
  of a two-state Markov chain of mean 0.2 s (``dropout_burst_s``), cut at 0.5 s
  (``dropout_burst_max_s``); ``occlusion_rate_hz`` 0, so the bursts are the only dropouts.

Measured with ``teleop-intent evaluate --preset quick`` (time split) on the 12 × 60 s stress
dataset, on the vision stream (RMSE, skill against persistence; seed 0, then seed 1):

=============  ==================  ==================  ==================
model          m = 1               m = 3               m = 6
=============  ==================  ==================  ==================
Persistence    3.3°, 4.0°          4.8°, 5.3°          7.8°, 7.9°
KalmanCV       −1.70, −0.97        −0.92, −0.60        −0.37, −0.29
KalmanCA       −4.19, −4.31        −2.61, −3.02        −1.63, −2.10
IMM            −1.22, −0.59        −0.55, −0.28        −0.11, −0.10
=============  ==================  ==================  ==================

Nearly all of the filters' excess error is in the dropouts: through a burst they coast on at
the last speed past a dead stop, where persistence holds (and their R, fitted to the
contaminated errors, makes them slow to notice the stop). Fusing the glove's FK angle, which
has no dropouts, rescues them (IMMFusion vis+fk: skill 0.69, 0.87 at m = 1). The quick stress
dataset (6 × 8 s) is too small to show it reliably: there KalmanCA fails and KalmanCV and IMM
do not.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace

# a world config as JSON values and back, as every config of the project: ``config_from_dict(
# WorldConfig, d)`` reads what ``config_to_dict`` wrote into a dataset's ``dataset.json``
from estimators.saving import config_from_dict, config_to_dict

__all__ = [
    "DEFAULT_OBJECTS",
    "DEFAULT_STYLES",
    "STRESS_STYLE",
    "CameraConfig",
    "CorrespondenceConfig",
    "GloveConfig",
    "LinkConfig",
    "ObjectConfig",
    "ObjectShape",
    "OperatorConfig",
    "OperatorStyle",
    "RobotConfig",
    "Scenario",
    "SessionKind",
    "StyleConfig",
    "VideoCodec",
    "WorldConfig",
    "config_from_dict",
    "config_to_dict",
]


class SessionKind(str, enum.Enum):
    """What a session is for (``Session.meta["kind"]``)."""

    TASK = "task"  # an object held and turned: ψ, ψ_vis, glove and robot joints
    MAPPING = "mapping"  # random hand poses, glove and robot joints paired, no object (ψ NaN)


class ObjectShape(str, enum.Enum):
    """Shape of a held object (drawn in the camera frames; sets how it rolls and slips)."""

    CUBOID = "cuboid"
    CYLINDER = "cylinder"
    SPHERE = "sphere"


class OperatorStyle(str, enum.Enum):
    """How an operator moves (one per session; see ``StyleConfig``)."""

    STEADY = "steady"  # slow, careful, rarely overshoots
    BRISK = "brisk"  # fast moves, often overshoots and corrects
    FIDGETY = "fidgety"  # medium speed, many small corrections, more tremor
    ABRUPT = "abrupt"  # quick moves that stop dead, then holds (the stress scenario's)


class Scenario(str, enum.Enum):
    """A named world (``WorldConfig.scenario``; ``teleop-intent simulate --scenario``)."""

    DEFAULT = "default"  # the paper's setting: 30 fps, the three styles, rare occlusions
    STRESS = "stress"  # 60 fps, gross marker errors, bursty dropouts, moves that stop dead


class VideoCodec(str, enum.Enum):
    """How ``--video`` writes the camera frames (both written and read back by this OpenCV)."""

    MJPG = "mjpg"  # Motion-JPEG in .avi: small, lossy, every frame independent
    FFV1 = "ffv1"  # FFV1 in .avi: lossless (the same pixels come back), about 10x larger

    @property
    def fourcc(self) -> str:
        return {VideoCodec.MJPG: "MJPG", VideoCodec.FFV1: "FFV1"}[self]


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


def _range(name: str, r: tuple[float, float], lo: float = -math.inf, hi: float = math.inf) -> None:
    _check(
        len(r) == 2 and lo <= r[0] <= r[1] <= hi,
        f"{name} must be a pair (low, high) with {lo} <= low <= high <= {hi}, got {r}",
    )


# -- operator ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StyleConfig:
    """One operator style: how fast, how far, how precisely an operator moves.

    Attributes
    ----------
    style : OperatorStyle
    speed : float
        Multiplies the speed of every move (1 = the reference operator).
    range_scale : float
        Fraction of ``OperatorConfig.goal_range_deg`` this operator uses.
    overshoot_prob : float
        Probability that a move overshoots its goal (then a correction comes back).
    overshoot_frac : float
        Mean overshoot as a fraction of the move's size.
    correction_prob : float
        Probability of a small correction during a dwell.
    tremor_deg : float
        RMS of the physiological tremor, degrees.
    dwell_scale : float
        Multiplies the dwell times.
    dead_stop_prob : float
        Probability that a move ends with a dead stop (``signals.dead_stop``: it speeds up
        smoothly and stops at once at its goal, without overshoot) instead of a minimum-jerk
        arrival. Default 0 (no draw is made for it then).
    """

    style: OperatorStyle
    speed: float
    range_scale: float
    overshoot_prob: float
    overshoot_frac: float
    correction_prob: float
    tremor_deg: float
    dwell_scale: float
    dead_stop_prob: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "style", OperatorStyle(self.style))
        _check(self.speed > 0 and self.dwell_scale > 0, "speed and dwell_scale must be > 0")
        _check(
            0 < self.range_scale <= 1.5, f"range_scale must be in (0, 1.5], got {self.range_scale}"
        )
        for n in ("overshoot_prob", "correction_prob", "dead_stop_prob"):
            _check(0 <= getattr(self, n) <= 1, f"{n} must be a probability")
        _check(0 <= self.overshoot_frac < 1, "overshoot_frac must be in [0, 1)")
        _check(0 <= self.tremor_deg < 5, "tremor_deg must be in [0, 5)")


#: The three styles of the default world (sessions cycle through them).
DEFAULT_STYLES: tuple[StyleConfig, ...] = (
    # careful: slow moves over most of the range, rare overshoot, little tremor
    StyleConfig(OperatorStyle.STEADY, 0.8, 0.85, 0.10, 0.06, 0.25, 0.15, 1.2),
    # quick: fast moves over the full range, overshoots half the time
    StyleConfig(OperatorStyle.BRISK, 1.4, 1.0, 0.45, 0.10, 0.30, 0.25, 0.8),
    # restless: many small corrections, more tremor
    StyleConfig(OperatorStyle.FIDGETY, 1.05, 0.9, 0.25, 0.08, 0.75, 0.35, 1.0),
)


@dataclass(frozen=True)
class OperatorConfig:
    """The operator's intent: move-and-wait goals of the object angle (the paper's strategy).

    A session is a sequence of goals, each reached with a minimum-jerk profile of random
    duration and then held for a dwell, with the session's style, plus physiological tremor.

    Attributes
    ----------
    goal_range_deg : float
        Goals are drawn within ±goal_range_deg·range_scale. Default 60 (the issue's range).
    min_step_deg : float
        Smallest change of goal. Default 8: smaller moves read as corrections.
    move_time_base_s, move_time_per_rad_s : float
        A move of Δ rad takes (base + per_rad·|Δ|) / speed seconds (Fitts-like: larger moves
        take longer), times a log-normal factor. Defaults 0.35 and 0.75: a 60° move in 1.1 s,
        peak speed about 1.8 rad/s for the reference operator.
    move_time_jitter : float
        Standard deviation of the log of that factor. Default 0.2.
    dwell_s : (float, float)
        Dwell after a move, uniform in this range (times the style's dwell_scale). Default
        0.6–2.5 s: the "wait" of move-and-wait.
    correction_deg : float
        Standard deviation of a small correction during a dwell. Default 1.5°.
    correction_time_s : (float, float)
        Duration of a correction or of the return after an overshoot. Default 0.25–0.5 s.
    tremor_hz : (float, float)
        Tremor frequency of a session, uniform in this range. Default 8–12 Hz (physiological).
    hold_drift_deg : float
        Standard deviation of a slow wander of the held angle (nobody holds perfectly still),
        deg. Default 0.6.
    hold_drift_tau_s : float
        Its time constant, s. Default 1.5.
    inverse_model_error : float
        Standard deviation of the relative error of the operator's internal model of how far
        the object turns per hand motion (one draw per session). Default 0.04.
    dead_stop_ramp : float
        Fraction of a dead-stop move spent speeding up (then it goes on at its peak speed and
        stops dead at the goal). Default 0.6. Only used by styles with ``dead_stop_prob`` > 0.
    styles : tuple of StyleConfig
        Session k uses style (k + object index) mod len(styles).
    """

    goal_range_deg: float = 60.0  # ± deg
    min_step_deg: float = 8.0  # deg
    move_time_base_s: float = 0.35  # s
    move_time_per_rad_s: float = 0.75  # s per rad of move
    move_time_jitter: float = 0.2  # std of log factor
    dwell_s: tuple[float, float] = (0.6, 2.5)  # s
    correction_deg: float = 1.5  # deg, std
    correction_time_s: tuple[float, float] = (0.25, 0.5)  # s
    tremor_hz: tuple[float, float] = (8.0, 12.0)  # Hz
    hold_drift_deg: float = 0.6  # deg, std
    hold_drift_tau_s: float = 1.5  # s
    inverse_model_error: float = 0.04  # relative, std per session
    dead_stop_ramp: float = 0.6  # fraction of a dead-stop move
    styles: tuple[StyleConfig, ...] = DEFAULT_STYLES

    def __post_init__(self) -> None:
        _check(0 < self.goal_range_deg <= 90, "goal_range_deg must be in (0, 90]")
        _check(
            0 <= self.min_step_deg < self.goal_range_deg,
            "min_step_deg must be in [0, goal_range_deg)",
        )
        _check(
            self.move_time_base_s > 0 and self.move_time_per_rad_s >= 0, "move times must be > 0"
        )
        _check(0 <= self.move_time_jitter < 1, "move_time_jitter must be in [0, 1)")
        _range("dwell_s", self.dwell_s, 0.0)
        _range("correction_time_s", self.correction_time_s, 0.05)
        _range("tremor_hz", self.tremor_hz, 0.1)
        _check(self.correction_deg >= 0, "correction_deg must be >= 0")
        _check(
            self.hold_drift_deg >= 0 and self.hold_drift_tau_s > 0, "hold drift: std >= 0, tau > 0"
        )
        _check(0 <= self.inverse_model_error < 0.5, "inverse_model_error must be in [0, 0.5)")
        _check(0 < self.dead_stop_ramp <= 1, "dead_stop_ramp must be in (0, 1]")
        styles = tuple(s if isinstance(s, StyleConfig) else StyleConfig(**s) for s in self.styles)
        _check(len(styles) > 0, "styles must not be empty")
        object.__setattr__(self, "styles", styles)


# -- glove ---------------------------------------------------------------------------------------
#: Loadings of the six hand synergies on the 11 glove joints (rad per unit activation), in
#: ``kinematics.DEXMO_JOINTS`` order: thumb rotation, split, bend; index split, bend; middle
#: split, bend; ring split, bend; little split, bend.
_SYNERGIES: tuple[tuple[float, ...], ...] = (
    # 1 object roll: thumb swings across the palm while the fingers lean the other way
    (0.30, 0.12, -0.04, 0.16, -0.05, 0.15, 0.00, 0.14, 0.04, 0.12, 0.05),
    # 2 grasp closure: every finger bends together
    (0.08, 0.05, 0.28, 0.00, 0.34, 0.00, 0.36, 0.00, 0.35, -0.02, 0.33),
    # 3 thumb opposition: thumb splits from the palm and bends
    (-0.14, 0.26, 0.18, 0.00, 0.04, 0.00, 0.02, 0.00, 0.00, 0.00, 0.00),
    # 4 spread: fingers fan out (index and little away from the middle)
    (0.00, 0.03, 0.00, -0.16, 0.02, -0.03, 0.00, 0.09, -0.02, 0.20, -0.03),
    # 5 index individuation: index flexes against ring and little
    (0.02, 0.00, 0.05, 0.03, 0.30, 0.01, 0.08, -0.02, -0.14, 0.00, -0.22),
    # 6 middle individuation: the middle finger flexes against index and little
    (0.00, -0.03, -0.06, 0.04, -0.12, 0.02, 0.28, -0.04, 0.02, 0.03, -0.10),
)


@dataclass(frozen=True)
class GloveConfig:
    """The operator's hand in the Dexmo-like glove: six synergies plus a little independence.

    Readings = posture + loadings · activations + independent finger motion, then encoder noise
    and quantisation, clipped to the glove's stops. With six synergies that carry nearly all
    the motion, a PCA of the readings has its knee at the 6th component (about 98 % of the
    variance), as the paper found; ``tests/test_synthetic_world.py`` checks it.

    Attributes
    ----------
    synergies : tuple of 6 tuples of 11 float
        Loadings (rad per unit activation), one tuple per synergy; the first is the rotation
        synergy that turns the held object.
    rest_posture : tuple of 11 float
        The relaxed hand in the glove (rad); an object's grasp adds to it.
    task_synergy_std : tuple of 5 float
        Standard deviation of the activations of synergies 2–6 while holding an object (grip
        adjustments); synergy 1 follows the operator's intent. Defaults chosen so that each
        synergy moves the glove by a similar amount (0.26–0.17 rad RMS): the PCA spectrum
        then falls gently over six components and drops by ~20x at the seventh.
    task_synergy_tau_s : tuple of 5 float
        Time constants of those adjustments (Ornstein–Uhlenbeck), s. Default 0.8 … 2.5 s.
    task_synergy_bound : float
        The adjustments saturate softly (tanh) at this many standard deviations: the held
        object limits how far the hand can close or open around it. Default 2.
    mapping_synergy_std : tuple of 6 float
        Standard deviation of the activations of the random poses of mapping sessions (wider
        than in a task: the paper's random configurations), balanced the same way.
    independent_std : float
        Standard deviation of each joint's motion outside the synergies, rad. Default 0.034:
        the ~2 % of variance beyond the 6th component.
    independent_tau_s : float
        Its time constant, s. Default 0.4.
    encoder_noise : float
        Standard deviation of the glove's encoder noise, rad. Default 0.002.
    resolution : float
        Quantisation step of the readings, rad. Default 2π/4096 (12-bit encoders).
    """

    synergies: tuple[tuple[float, ...], ...] = _SYNERGIES
    rest_posture: tuple[float, ...] = (0.70, 0.45, 0.35, 0.0, 0.45, 0.0, 0.45, 0.0, 0.45, 0.0, 0.45)
    task_synergy_std: tuple[float, ...] = (0.35, 0.64, 0.72, 0.455, 0.52)
    task_synergy_tau_s: tuple[float, ...] = (1.5, 1.2, 2.5, 0.8, 1.0)
    task_synergy_bound: float = 2.0  # standard deviations
    mapping_synergy_std: tuple[float, ...] = (1.0, 0.53, 1.0, 1.1, 0.7, 0.76)
    independent_std: float = 0.034  # rad
    independent_tau_s: float = 0.4  # s
    encoder_noise: float = 0.002  # rad
    resolution: float = 2 * math.pi / 4096  # rad, 12-bit

    def __post_init__(self) -> None:
        syn = tuple(tuple(float(v) for v in row) for row in self.synergies)
        _check(
            len(syn) >= 1 and all(len(r) == 11 for r in syn),
            "synergies must be k tuples of 11 loadings",
        )
        object.__setattr__(self, "synergies", syn)
        _check(len(self.rest_posture) == 11, "rest_posture must hold 11 angles")
        k = len(syn)
        _check(len(self.task_synergy_std) == k - 1, f"task_synergy_std must hold {k - 1} values")
        _check(
            len(self.task_synergy_tau_s) == k - 1, f"task_synergy_tau_s must hold {k - 1} values"
        )
        _check(len(self.mapping_synergy_std) == k, f"mapping_synergy_std must hold {k} values")
        _check(
            all(v >= 0 for v in self.task_synergy_std + self.mapping_synergy_std),
            "stds must be >= 0",
        )
        _check(all(v > 0 for v in self.task_synergy_tau_s), "time constants must be > 0")
        _check(self.task_synergy_bound > 0, "task_synergy_bound must be > 0")
        _check(
            self.independent_std >= 0 and self.independent_tau_s > 0,
            "independent motion: std >= 0, tau > 0",
        )
        _check(
            self.encoder_noise >= 0 and self.resolution >= 0,
            "encoder_noise and resolution must be >= 0",
        )

    @property
    def n_synergies(self) -> int:
        return len(self.synergies)


# -- glove -> Allegro ----------------------------------------------------------------------------
@dataclass(frozen=True)
class CorrespondenceConfig:
    """The world's true glove → Allegro correspondence (the mapping a learned model must find).

    A nonlinear joint-space map, written per finger: abduction from the split reading, shrinking
    as the finger closes (a product coupling); the three flexion joints from one bend reading
    through a linear, a sigmoid-gated and a coupled term; the ring finger driven by the ring
    and the little readings together (the Allegro has no little finger); the thumb's four
    joints from three readings through tanh couplings; per-finger calibration offsets; a smooth
    saturation into the Allegro's limits. In mapping sessions the paired robot pose also
    carries the inconsistency of a person who sets both devices by hand.

    It is neither the toolkit's fingertip retargeter nor a network of the paper's 11→6→6→16
    shape, so a model under test cannot be the world's own formula.

    Attributes
    ----------
    finger_offsets : tuple of 4 float
        Calibration offset added to the flexion joints of index, middle, ring, thumb (rad).
    abduction_offsets : tuple of 4 float
        Offset of the abduction joints 0, 4, 8 and the thumb's joint 13 (rad).
    abduction_gain : float
        Allegro abduction per rad of glove split. Default 1.15.
    abduction_closing_loss : float
        Fraction of the abduction lost when a finger is fully closed. Default 0.45.
    proximal_gain : float
        Proximal flexion per rad of bend. Default 0.95.
    middle_gain : float
        Middle flexion per rad of bend, gated by a sigmoid (the middle joint follows once the
        proximal one has moved). Default 1.25.
    middle_onset : float
        Bend (rad) at which the middle joint's gate is half open. Default 0.55.
    distal_coupling : float
        Distal flexion per rad of middle flexion (like the human DIP–PIP coupling). Default 0.7.
    ring_little_mix : float
        Weight of the little-finger readings in the Allegro ring finger. Default 0.35.
    thumb_rotation_gain : float
        Allegro joint 12 per rad of glove thumb rotation. Default 1.0.
    thumb_split_gain : float
        Allegro joint 13 per unit tanh of thumb split. Default 0.9.
    saturation_sharpness : float
        Sharpness (1/rad) of the smooth saturation at the joint limits. Default 25.
    inconsistency_std : float
        Standard deviation of the pose inconsistency of mapping pairs, rad. Default 0.085: a
        good learned map then reaches an RMSE near the paper's 0.087–0.093 rad.
    inconsistency_tau_s : float
        Its time constant (a person holds a pose, then sets the next), s. Default 0.5.
    """

    finger_offsets: tuple[float, float, float, float] = (0.05, -0.03, 0.04, -0.06)  # rad
    abduction_offsets: tuple[float, float, float, float] = (0.03, -0.02, 0.02, 0.04)  # rad
    abduction_gain: float = 1.15
    abduction_closing_loss: float = 0.45
    proximal_gain: float = 0.95
    middle_gain: float = 1.25
    middle_onset: float = 0.55  # rad of bend
    distal_coupling: float = 0.7
    ring_little_mix: float = 0.35
    thumb_rotation_gain: float = 1.0
    thumb_split_gain: float = 0.9
    saturation_sharpness: float = 25.0  # 1/rad
    inconsistency_std: float = 0.085  # rad
    inconsistency_tau_s: float = 0.5  # s

    def __post_init__(self) -> None:
        _check(
            len(self.finger_offsets) == 4 and len(self.abduction_offsets) == 4,
            "offsets: 4 values each",
        )
        _check(0 <= self.abduction_closing_loss < 1, "abduction_closing_loss must be in [0, 1)")
        _check(0 <= self.ring_little_mix <= 1, "ring_little_mix must be in [0, 1]")
        _check(self.saturation_sharpness > 0, "saturation_sharpness must be > 0")
        _check(
            self.inconsistency_std >= 0 and self.inconsistency_tau_s > 0,
            "inconsistency: std >= 0, tau > 0",
        )


# -- link and robot ------------------------------------------------------------------------------
@dataclass(frozen=True)
class LinkConfig:
    """The delayed 4G link between glove and robot.

    By default each session has one round-trip delay, uniform in ``delay_ms``, and each packet
    that delay plus a correlated jitter. With ``rtt`` set, each packet's delay comes instead from
    a measured RTT trace or a parametric RTT model (``evaluation.delay``), and ``delay_ms``,
    ``jitter_ms`` and ``jitter_tau_s`` are not used.

    Attributes
    ----------
    delay_ms : (float, float)
        Round-trip delay of a session, uniform in this range. Default 76–100 ms (the paper's
        measurement over 4G). Not used when ``rtt`` is set.
    jitter_ms : float
        Standard deviation of each packet's delay around the session's, ms (correlated in
        time; packets may arrive out of order and the robot keeps the newest). Default 4. Not
        used when ``rtt`` is set.
    jitter_tau_s : float
        Time constant of the jitter, s. Default 0.3. Not used when ``rtt`` is set.
    rtt : str
        Where each packet's round-trip delay comes from instead. ``""`` (the default): the
        uniform delay plus jitter above, exactly as without this field. A string whose part
        before the first ``:`` is ``lognormal``: an ``evaluation.delay.RTTModel`` in
        ``RTTModel.from_string`` syntax, e.g. ``lognormal:shift=40,median=80,sigma=0.3,
        p_spike=0.02,spike_median=400,burst=0.7,rho=0.9,step=0.05`` (checked here: a bad one is
        a ValueError saying what is wrong). Anything else: the path of an RTT trace file, in any
        format ``evaluation.delay.read_rtt_trace`` reads (a CSV ``t,rtt_ms``, a bare RTT sample,
        ``ping`` output), relative to the working directory; it is read when the world is
        simulated (``simulate_dataset`` reads it before any session, so a missing or bad file is
        its one-line ``TraceError`` naming the file and the line). Each task session's packet
        delays are then ``evaluation.delay.delays_for_session(source, t, seed=…,
        session_index=0)`` at the simulation times: the whole round trip (share 1), the trace
        cycled from a random offset or the model's fresh series, the seed drawn from the
        session's link stream (``robot.draw_link``). A trace without times (a bare RTT sample)
        gives one RTT per packet, and so does a model without ``step``: one per simulation step
        (``WorldConfig.sim_rate_hz``), at which a model's ``rho`` then applies.
    """

    delay_ms: tuple[float, float] = (76.0, 100.0)  # ms
    jitter_ms: float = 4.0  # ms, std
    jitter_tau_s: float = 0.3  # s
    rtt: str = ""  # "": uniform + jitter; "lognormal:…": an RTT model; else an RTT trace file

    def __post_init__(self) -> None:
        _range("delay_ms", self.delay_ms, 0.0, 5000.0)
        _check(self.jitter_ms >= 0 and self.jitter_tau_s > 0, "jitter: std >= 0, tau > 0")
        _check(
            isinstance(self.rtt, str),
            f"rtt must be a string ('', an RTT model 'lognormal:…' or a trace file), got {self.rtt!r}",
        )
        if not self.rtt:
            return
        if self.rtt_is_model:
            from evaluation.delay import RTTModel  # here only: the default world needs none of it

            try:
                RTTModel.from_string(self.rtt)
            except ValueError as exc:
                raise ValueError(f"rtt: {exc}") from None
            return
        _check(
            bool(self.rtt.strip()) and "\x00" not in self.rtt,
            f"rtt must be '', an RTT model 'lognormal:…' or the path of an RTT trace file, got {self.rtt!r}",
        )

    @property
    def rtt_is_model(self) -> bool:
        """Whether ``rtt`` is an RTT model string (its part before the first ``:`` is
        ``lognormal``) rather than a trace file (or ``""``)."""
        return self.rtt.partition(":")[0].strip().lower() == "lognormal"


@dataclass(frozen=True)
class RobotConfig:
    """The Allegro hand's joint controllers.

    Attributes
    ----------
    time_constant_s : float
        First-order lag of every joint behind its command, s. Default 0.04 (tens of ms).
    time_constant_spread : float
        Relative spread of the lag between joints (uniform ±). Default 0.2.
    encoder_noise : float
        Standard deviation of the joint encoders, rad. Default 0.001.
    """

    time_constant_s: float = 0.04  # s
    time_constant_spread: float = 0.2  # relative
    encoder_noise: float = 0.001  # rad

    def __post_init__(self) -> None:
        _check(self.time_constant_s > 0, "time_constant_s must be > 0")
        _check(0 <= self.time_constant_spread < 1, "time_constant_spread must be in [0, 1)")
        _check(self.encoder_noise >= 0, "encoder_noise must be >= 0")


# -- objects -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ObjectConfig:
    """A held object: its size, how the hand holds it and how it turns and slips.

    ψ = lever_gain · (θ − θ_grasp) through a compliance lag, plus slip and a calibration
    offset, where θ is the grasp angle of the Allegro's fingertips (``kinematics.grasp_angle``)
    and θ_grasp its value at the object's grasp.

    Attributes
    ----------
    name : str
    shape : ObjectShape
    size_m : float
        Edge (cuboid) or diameter (cylinder, sphere), m; also the drawn size.
    friction : float
        Coefficient of friction at the fingertips. Slip starts above an angular speed
        proportional to it.
    grasp_closure, grasp_spread, grasp_roll : float
        Activations of synergies 2 (closure), 4 (spread) and 1 (roll) that hold this object at
        ψ = 0; the roll puts ψ = 0 in the middle of the angles the hand can reach.
    lever_gain : float
        Object rotation per rad of the thumb–fingers line: 1 for a rigid grasp, more when the
        object rolls on the fingertips (the smaller and rounder, the more).
    compliance_tau_s : float
        The object's lag behind the fingers through the soft contacts, s.
    slip_onset_per_friction : float
        Angular speed (rad/s) per unit friction above which the grip slips.
    slip_loss : float
        Fraction of the object's speed above the onset lost to slip (it accumulates).
    """

    name: str
    shape: ObjectShape
    size_m: float
    friction: float
    grasp_closure: float
    grasp_spread: float
    grasp_roll: float
    lever_gain: float
    compliance_tau_s: float
    slip_onset_per_friction: float = 2.5  # rad/s per unit friction
    slip_loss: float = 0.05  # fraction of the excess speed

    def __post_init__(self) -> None:
        object.__setattr__(self, "shape", ObjectShape(self.shape))
        _check(
            bool(self.name) and self.name.isidentifier(),
            f"object name must be an identifier, got {self.name!r}",
        )
        _check(0.01 <= self.size_m <= 0.2, "size_m must be in [0.01, 0.2]")
        _check(0 < self.friction <= 2, "friction must be in (0, 2]")
        _check(0.2 <= self.lever_gain <= 5, "lever_gain must be in [0.2, 5]")
        _check(0 < self.compliance_tau_s < 1, "compliance_tau_s must be in (0, 1)")
        _check(self.slip_onset_per_friction > 0, "slip_onset_per_friction must be > 0")
        _check(0 <= self.slip_loss < 1, "slip_loss must be in [0, 1)")

    @property
    def slip_onset(self) -> float:
        """Angular speed above which the grip slips, rad/s."""
        return self.slip_onset_per_friction * self.friction


#: The paper's three objects (sizes and frictions of ordinary household items). The lever gains
#: are about the fingertip separation (~11 cm) over the object's size, as for a rolling contact.
DEFAULT_OBJECTS: tuple[ObjectConfig, ...] = (
    # a 5 cm box: flat faces, grippy, stiff contact
    ObjectConfig("cuboid", ObjectShape.CUBOID, 0.05, 0.9, 0.6, 0.0, 0.20, 2.2, 0.030),
    # a 5.5 cm can: smoother, rolls about its axis
    ObjectConfig("cylinder", ObjectShape.CYLINDER, 0.055, 0.7, 0.9, -0.2, 0.30, 2.0, 0.040),
    # a 4.5 cm ball: rolls most, slips first, softest contact
    ObjectConfig("sphere", ObjectShape.SPHERE, 0.045, 0.5, 0.4, 0.2, 0.20, 2.4, 0.055),
)


# -- camera --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraConfig:
    """The pinhole camera and the two ArUco markers it sees, and what spoils its frames.

    Attributes
    ----------
    width, height : int
        Image size, px. Default 640×480.
    focal_px : float
        Focal length, px. Default 600 (a ~56° horizontal field of view at 640 px).
    distance_m : float
        Distance from the camera to the markers' plane, m. Default 0.25.
    marker_size_m : float
        Side of each marker's black square, m. Default 0.03 (72 px at the default distance; a
        white margin of one cell surrounds it, as printed markers have).
    dictionary : str
        OpenCV dictionary of the markers. Default DICT_4X4_50.
    hand_marker_id, object_marker_id : int
        Marker ids. Defaults 0 (hand) and 1 (object).
    hand_marker_uv, object_marker_uv : (float, float)
        Where the markers sit in the image, as fractions of width and height; the object's
        moves from there with the fingertips' centroid.
    hand_marker_angle_deg : float
        How the hand marker is stuck on (ψ_vis is relative to it, so this cancels). Default 4.
    exposure_s : float
        Exposure time, s: the object marker is blurred over the arc it turns meanwhile.
        Default 0.03 (indoor light at 30 fps).
    noise_std : float
        Sensor noise, grey levels (of 255). Default 2.5.
    defocus_px : float
        Gaussian blur of the optics (applied to the markers' print), px. Default 0.6.
    gain_std : float
        Slow brightness changes: standard deviation of the gain (OU, ``gain_tau_s``). Default
        0.08.
    gain_tau_s : float
        Default 3 s.
    flicker_std : float
        Frame-to-frame brightness flicker (relative). Default 0.01.
    shake_deg, shake_px : float
        Camera shake: standard deviation of roll (deg) and of image translation (px), OU with
        ``shake_tau_s``. Defaults 0.3° and 1.5 px.
    shake_tau_s : float
        Default 0.25 s.
    occlusion_rate_hz : float
        Occlusions (a finger or the other hand passing in front of a marker) per second.
        Default 0.08.
    occlusion_s : (float, float)
        Duration of an occlusion, uniform. Default 0.15–0.8 s.
    occlude_hand_prob : float
        Probability that an occlusion hides the hand marker rather than the object's. Default
        0.25.
    noise_bank : int
        Sensor-noise frames drawn per session (a little larger than the image); a frame adds a
        randomly placed window of one of them: Gaussian noise of the right statistics at a
        fraction of the cost of fresh noise per frame. Default 12.
    marker_error_fraction : float
        Fraction of frames in which the object marker is misread by a gross error (a corner
        caught on a glint, a blurred edge); the frame shows the marker turned by the error, so
        the ArUco reading — and a video's — carries it. With the frames' own fine noise this
        makes ψ_vis − ψ a contaminated Gaussian: heavy-tailed. Default 0 (none; nothing drawn).
    marker_error_deg : (float, float)
        The size of a gross error, uniform in this range, of random sign, deg. Default 3–10.
    dropout_fraction : float
        Long-run fraction of frames in which a glare hides the object marker (a bright patch
        drawn over it: no detection), in bursts from a two-state Markov chain
        (``signals.burst_mask``, the Gilbert model). Default 0 (none; nothing drawn).
    dropout_burst_s : float
        Mean length of a burst before the cap, s. Default 0.15.
    dropout_burst_max_s : float
        Longest burst, s (a burst is cut there). Default 0.5.
    """

    width: int = 640  # px
    height: int = 480  # px
    focal_px: float = 600.0  # px
    distance_m: float = 0.25  # m
    marker_size_m: float = 0.03  # m
    dictionary: str = "DICT_4X4_50"
    hand_marker_id: int = 0
    object_marker_id: int = 1
    hand_marker_uv: tuple[float, float] = (0.27, 0.62)  # fractions of (width, height)
    object_marker_uv: tuple[float, float] = (0.62, 0.45)
    hand_marker_angle_deg: float = 4.0  # deg
    exposure_s: float = 0.03  # s
    noise_std: float = 2.5  # grey levels
    defocus_px: float = 0.6  # px
    gain_std: float = 0.08  # relative
    gain_tau_s: float = 3.0  # s
    flicker_std: float = 0.01  # relative
    shake_deg: float = 0.3  # deg
    shake_px: float = 1.5  # px
    shake_tau_s: float = 0.25  # s
    occlusion_rate_hz: float = 0.08  # 1/s
    occlusion_s: tuple[float, float] = (0.15, 0.8)  # s
    occlude_hand_prob: float = 0.25
    noise_bank: int = 12
    marker_error_fraction: float = 0.0  # of frames
    marker_error_deg: tuple[float, float] = (3.0, 10.0)  # deg, |error|
    dropout_fraction: float = 0.0  # of frames, long run
    dropout_burst_s: float = 0.15  # s, mean before the cap
    dropout_burst_max_s: float = 0.5  # s

    def __post_init__(self) -> None:
        _check(
            32 <= self.width <= 8192 and 32 <= self.height <= 8192,
            "width and height must be in [32, 8192]",
        )
        _check(
            self.focal_px > 0 and self.distance_m > 0 and self.marker_size_m > 0,
            "focal, distance, size > 0",
        )
        _check(self.hand_marker_id != self.object_marker_id, "the two markers need different ids")
        for n in ("hand_marker_uv", "object_marker_uv"):
            uv = getattr(self, n)
            _check(
                len(uv) == 2 and all(0.05 <= v <= 0.95 for v in uv),
                f"{n} must be two fractions in [0.05, 0.95]",
            )
        _check(
            self.marker_px >= 12, f"markers would be {self.marker_px:.1f} px: too small to detect"
        )
        nonnegative = ("exposure_s", "noise_std", "defocus_px", "gain_std", "flicker_std",
                       "shake_deg", "shake_px", "occlusion_rate_hz")
        for n in nonnegative:
            _check(getattr(self, n) >= 0, f"{n} must be >= 0")
        _check(self.gain_tau_s > 0 and self.shake_tau_s > 0, "time constants must be > 0")
        _range("occlusion_s", self.occlusion_s, 0.0)
        _check(0 <= self.occlude_hand_prob <= 1, "occlude_hand_prob must be a probability")
        _check(self.noise_bank >= 2, "noise_bank must be >= 2")
        _check(
            0 <= self.marker_error_fraction <= 0.5,
            f"marker_error_fraction must be in [0, 0.5], got {self.marker_error_fraction}",
        )
        _range("marker_error_deg", self.marker_error_deg, 0.0, 45.0)
        _check(
            0 <= self.dropout_fraction <= 0.9,
            f"dropout_fraction must be in [0, 0.9], got {self.dropout_fraction}",
        )
        _check(
            self.dropout_burst_s > 0 and self.dropout_burst_max_s > 0,
            "dropout_burst_s and dropout_burst_max_s must be > 0",
        )

    @property
    def marker_px(self) -> float:
        """Side of a marker's black square in the image, px."""
        return self.focal_px * self.marker_size_m / self.distance_m

    @property
    def px_per_m(self) -> float:
        """Image scale at the markers' plane, px per m."""
        return self.focal_px / self.distance_m

    def scaled(self, factor: float) -> CameraConfig:
        """The same camera at ``factor`` times the resolution (markers keep their place)."""
        return replace(
            self,
            width=int(round(self.width * factor)),
            height=int(round(self.height * factor)),
            focal_px=self.focal_px * factor,
            shake_px=self.shake_px * factor,
            defocus_px=self.defocus_px * max(factor, 0.5),
        )


# -- the world -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class WorldConfig:
    """The whole synthetic world: sizes of the dataset and every component's parameters.

    Attributes
    ----------
    name : str
        The dataset's name. Default ``synthetic``.
    fps : float
        Frame rate of camera, glove and robot samples in the dataset. Default 30 (the paper's).
    sim_rate_hz : float
        Internal rate of the continuous parts (intent, link, robot, contact), an integer
        multiple of ``fps``. Default 240 (8 steps per frame).
    task_sessions_per_object : int
        Default 4.
    task_duration_s : float
        Default 60.
    mapping_sessions : int
        Sessions of random hand poses (glove and robot pairs). Default 3.
    mapping_duration_s : float
        Default 60.
    calibration_offset_deg : float
        Standard deviation of the per-session offset between ψ and the hand's geometry
        (markers stuck on anew, object regrasped), deg. Default 1.5.
    objects, operator, glove, mapping, link, robot, camera :
        The components.
    """

    name: str = "synthetic"
    fps: float = 30.0  # Hz
    sim_rate_hz: float = 240.0  # Hz
    task_sessions_per_object: int = 4
    task_duration_s: float = 60.0  # s
    mapping_sessions: int = 3
    mapping_duration_s: float = 60.0  # s
    calibration_offset_deg: float = 1.5  # deg, std per session
    objects: tuple[ObjectConfig, ...] = DEFAULT_OBJECTS
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    glove: GloveConfig = field(default_factory=GloveConfig)
    # the true glove → Allegro correspondence (the key "mapping" of dataset.json, [world.mapping])
    mapping: CorrespondenceConfig = field(default_factory=CorrespondenceConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)

    def __post_init__(self) -> None:
        _check(0 < self.fps <= 1000, "fps must be in (0, 1000]")
        ratio = self.sim_rate_hz / self.fps
        _check(
            ratio >= 2 and abs(ratio - round(ratio)) < 1e-9,
            "sim_rate_hz must be an integer multiple (>= 2) of fps",
        )
        _check(
            self.task_sessions_per_object >= 0 and self.mapping_sessions >= 0,
            "session counts must be >= 0",
        )
        _check(
            self.task_sessions_per_object + self.mapping_sessions > 0,
            "the world needs at least one session",
        )
        _check(self.task_duration_s * self.fps >= 2 and self.mapping_duration_s * self.fps >= 2,
               "sessions need at least 2 frames")
        _check(self.calibration_offset_deg >= 0, "calibration_offset_deg must be >= 0")
        objs = tuple(o if isinstance(o, ObjectConfig) else ObjectConfig(**o) for o in self.objects)
        _check(len(objs) > 0 or self.task_sessions_per_object == 0, "task sessions need objects")
        names = [o.name for o in objs]
        _check(len(set(names)) == len(names), f"object names must be unique, got {names}")
        object.__setattr__(self, "objects", objs)

    @classmethod
    def scenario(cls, name: Scenario | str) -> WorldConfig:
        """A named world: ``default`` is ``WorldConfig()``; ``stress`` is the world on which the
        classical filters fall apart (see this module's docstring for its settings).

        Raises
        ------
        ValueError
            For an unknown name (the message lists the valid ones).
        """
        try:
            which = Scenario(name)
        except ValueError:
            valid = ", ".join(s.value for s in Scenario)
            raise ValueError(f"unknown scenario {name!r}; valid: {valid}") from None
        if which is Scenario.STRESS:
            return _stress_world()
        return cls()

    def quick(self) -> WorldConfig:
        """This world at the test size: 2 sessions per object of 8 s, one mapping session of
        10 s, the camera at 3/4 of its resolution (480×360 by default: markers of 54 px, which
        still read to ~0.15°)."""
        return replace(
            self,
            name=f"{self.name}-quick",
            task_sessions_per_object=min(self.task_sessions_per_object, 2),
            task_duration_s=min(self.task_duration_s, 8.0),
            mapping_sessions=min(self.mapping_sessions, 1),
            mapping_duration_s=min(self.mapping_duration_s, 10.0),
            camera=self.camera.scaled(0.75),
        )


#: The operator of the stress scenario: quick moves over the whole range, most of them ending in
#: a dead stop, no overshoot, few corrections, little tremor (the holds are still).
STRESS_STYLE = StyleConfig(
    OperatorStyle.ABRUPT, speed=2.5, range_scale=1.0, overshoot_prob=0.0, overshoot_frac=0.0,
    correction_prob=0.2, tremor_deg=0.1, dwell_scale=0.8, dead_stop_prob=0.8,
)


def _stress_world() -> WorldConfig:
    """``Scenario.STRESS``: the default world changed where this module's docstring says."""
    base = WorldConfig()
    return replace(
        base,
        name="stress",
        fps=60.0,  # sim_rate_hz 240 stays: 4 steps per frame
        # stiff contacts: the object stops when the fingers stop
        objects=tuple(replace(o, compliance_tau_s=0.006) for o in base.objects),
        operator=replace(base.operator, hold_drift_deg=0.3, styles=(STRESS_STYLE,)),
        # a still grip: without the robot's and the contacts' lags to smooth them, the default
        # grip adjustments and finger motion (rough, Ornstein-Uhlenbeck) would shake ψ by
        # ~0.5° a frame during holds
        glove=replace(
            base.glove,
            task_synergy_std=tuple(0.2 * s for s in base.glove.task_synergy_std),
            independent_std=0.01,
        ),
        robot=replace(base.robot, time_constant_s=0.008),  # quick joints: no smoothing of stops
        camera=replace(
            base.camera,
            exposure_s=0.008,  # bright light at 60 fps
            occlusion_rate_hz=0.0,  # the glare bursts below are the only dropouts
            marker_error_fraction=0.15,
            marker_error_deg=(3.0, 10.0),
            dropout_fraction=0.10,
            dropout_burst_s=0.2,
            dropout_burst_max_s=0.5,
        ),
    )
