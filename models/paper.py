"""The paper's whole system in one call: KinRegressor → two encoders → stacking ensemble.

Algorithm 1 of the paper, per frame n: ψ_kin[n] = KinRegressor(q_arh[n]); ŷ_vis = encoder over
the last 10 ψ_vis; ŷ_kin = encoder over the last 20 ψ_kin; Y = α·ŷ_vis + β·ŷ_kin.
:func:`fit_paper_pipeline` trains all of it from sessions; :class:`PaperPipeline` runs it frame
by frame (``step``) or per session, and builds the two-stream ``Series`` (ψ_vis, ψ_kin) the
evaluation scores every predictor on.

Sessions are duck-typed (this package may not import ``evaluation``): anything with ``t``,
``psi``, ``psi_vis`` (N,) and ``q_arh`` (N, 16) arrays, and optionally ``name`` and ``object``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from estimators.interface import BasePredictor, Series, Stream
from models.encoder import EncoderConfig, EncoderPredictor
from models.ensemble import StackingEnsemble
from models.kin import KinRegressor
from models.presets import ModelKind, Preset, preset_config

__all__ = ["PaperPipeline", "fit_paper_pipeline"]

#: The stream columns of the pipeline's series, in order.
STREAMS = (Stream.VIS.value, Stream.KIN.value)


def _need(session: Any, key: str) -> NDArray[np.float64]:
    a = getattr(session, key, None)
    if a is None:
        raise ValueError(
            f"session {getattr(session, 'name', '?')!r} has no {key}: the paper pipeline needs"
            " t, psi, psi_vis and q_arh"
        )
    return np.asarray(a, dtype=np.float64)


@dataclass
class PaperPipeline:
    """The fitted paper system.

    Attributes
    ----------
    kin : KinRegressor
        q_arh (16,) → ψ_kin.
    encoder_vis, encoder_kin : EncoderPredictor
        r = 10 on ψ_vis, r = 20 on ψ_kin (by default).
    ensemble : StackingEnsemble
        α·ŷ_vis + β·ŷ_kin, fitted on the validation split.
    fit_s : dict of str to float
        Training time of each part, s.
    """

    kin: KinRegressor
    encoder_vis: EncoderPredictor
    encoder_kin: EncoderPredictor
    ensemble: StackingEnsemble
    fit_s: dict[str, float] = field(default_factory=dict)

    def kin_stream(self, session: Any) -> NDArray[np.float64]:
        """ψ_kin (rad) of every frame of a session, shape (N,)."""
        return self.kin.predict(_need(session, "q_arh"))

    def series(self, session: Any) -> Series:
        """The two-stream series (ψ_vis, ψ_kin) of a session, reference ψ attached."""
        return Series(
            t=_need(session, "t"),
            z=np.stack([_need(session, "psi_vis"), self.kin_stream(session)], axis=1),  # (N, 2)
            streams=STREAMS,
            psi=_need(session, "psi"),
            name=str(getattr(session, "name", "")),
            object=str(getattr(session, "object", "")),
        )

    def predictors(self) -> dict[str, tuple[BasePredictor, tuple[str, ...]]]:
        """The fitted ψ predictors and the stream(s) each reads, for the evaluation."""
        return {
            "Encoder[vis]": (self.encoder_vis, (Stream.VIS.value,)),
            "Encoder[kin]": (self.encoder_kin, (Stream.KIN.value,)),
            "StackingEnsemble": (self.ensemble, STREAMS),
        }

    def predict_session(self, session: Any) -> NDArray[np.float64]:
        """The ensemble's ψ̂[n + m] for every frame of a session, shape (N,) (rad)."""
        return self.ensemble.predict_series(self.series(session))

    def reset(self) -> None:
        """Start of a new session."""
        self.ensemble.reset()

    def step(self, psi_vis: float, q_arh: ArrayLike) -> float:
        """One frame of Algorithm 1: ψ_vis[n] (NaN = not detected) and q_arh[n] (16,) →
        ψ̂[n + m] (rad). Changes the encoders' windows."""
        kin = self.kin.predict_one(q_arh)
        return self.ensemble.step((float(psi_vis), kin))  # a tuple of floats: the checks' fast path


def fit_paper_pipeline(
    train_sessions: Sequence[Any],
    val_sessions: Sequence[Any],
    preset: Preset | str = Preset.STANDARD,
    *,
    lookahead: int = 1,
    window_vis: int = 10,
    window_kin: int = 20,
    encoder_config: EncoderConfig | None = None,
    seed: int = 0,
    progress: bool = True,
) -> PaperPipeline:
    """Train the paper's system on the training sessions, tuned on the validation sessions.

    1. ``KinRegressor`` on (q_arh, ψ) of the training frames (early stopping on validation).
    2. ψ_kin of every training and validation frame by that regressor.
    3. ``EncoderPredictor(window_vis)`` on ψ_vis and ``EncoderPredictor(window_kin)`` on ψ_kin,
       each with the reference ψ[n + m] as target.
    4. ``StackingEnsemble`` weights α, β on the encoders' predictions over the validation
       sessions.

    Parameters
    ----------
    train_sessions, val_sessions : sequence of sessions
        E.g. ``split.train`` and ``split.val`` of ``evaluation.split_sessions``; each with
        ``t``, ``psi``, ``psi_vis`` and ``q_arh``.
    preset : Preset
        Training schedules (``models.presets``).
    lookahead : int
        m, frames ahead (paper: 1).
    window_vis, window_kin : int
        r of the two encoders (paper: 10 and 20).
    encoder_config : EncoderConfig, optional
        Architecture of both encoders (default: the paper's).
    seed : int
        Seed of every network's weights and shuffling.
    progress : bool
        Progress bars on a terminal.

    Returns
    -------
    PaperPipeline
    """
    train_sessions, val_sessions = list(train_sessions), list(val_sessions)
    if not train_sessions or not val_sessions:
        raise ValueError("fit_paper_pipeline needs training and validation sessions")
    fit_s: dict[str, float] = {}

    t0 = time.perf_counter()
    kin = KinRegressor(train_config=preset_config(preset, ModelKind.KIN, seed=seed, progress=progress))
    kin.fit(
        [_need(s, "q_arh") for s in train_sessions],
        [_need(s, "psi") for s in train_sessions],
        val=([_need(s, "q_arh") for s in val_sessions], [_need(s, "psi") for s in val_sessions]),
    )
    fit_s["KinRegressor"] = time.perf_counter() - t0

    enc_cfg = preset_config(preset, ModelKind.ENCODER, seed=seed, progress=progress)
    enc_vis = EncoderPredictor(window_vis, lookahead, encoder_config, enc_cfg, name="Encoder[vis]")
    enc_kin = EncoderPredictor(window_kin, lookahead, encoder_config, enc_cfg, name="Encoder[kin]")
    ensemble = StackingEnsemble([(enc_vis, Stream.VIS), (enc_kin, Stream.KIN)], bias=False)
    pipe = PaperPipeline(kin, enc_vis, enc_kin, ensemble, fit_s)
    train_series = [pipe.series(s) for s in train_sessions]
    val_series = [pipe.series(s) for s in val_sessions]

    # the ensemble fits both encoders on train (val for early stopping), then α, β on val
    t0 = time.perf_counter()
    ensemble.fit(train_series, val_series)
    fit_s["Encoders+Stacking"] = time.perf_counter() - t0
    fit_s["Encoder[vis]"] = enc_vis.train_result_.fit_s if enc_vis.train_result_ else float("nan")
    fit_s["Encoder[kin]"] = enc_kin.train_result_.fit_s if enc_kin.train_result_ else float("nan")
    return pipe
