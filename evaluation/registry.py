"""The models of a run: what each is called, which stream it reads, how to build it.

Each ``ModelSpec`` builds an unfitted predictor for a lookahead m; the runner fits it on the
training series (the spec's stream columns only), tunes on validation, and scores it on test.
A spec whose code or inputs are missing is skipped with the reason, never silently.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from estimators.interface import Predictor

__all__ = ["STREAM_INPUTS", "Family", "ModelSpec", "default_specs"]


class Family(str, enum.Enum):
    """Classical filters vs learned networks (the DM test compares the best of each)."""

    CLASSICAL = "classical"
    LEARNED = "learned"


@dataclass(frozen=True)
class ModelSpec:
    """One model of the run.

    Attributes
    ----------
    name : str
        Model name in the results (``Persistence``, ``KalmanCV``, ``IMM``, ``Encoder`` …).
    stream : str
        ``vis``, ``kin``, ``fk`` or ``both``.
    inputs : tuple of str
        The stream columns the predictor reads, in order (``("vis", "kin")`` for ``both``).
    family : Family
    window : int
        Its input window r (frames; 1 for a filter).
    build : callable (lookahead, context) -> Predictor
        Makes the unfitted predictor. ``context`` holds the run's settings and, under
        ``"bases"``, the fitted predictors of ``bases`` (same fold and m).
    fit_once : bool
        The runner fits it at the first m and starts every other m from a copy with
        ``lookahead`` set (the filters: fitted by the likelihood of one-step innovations their
        parameters do not depend on m, so the copy gives the same numbers as a refit; fitted by
        forecast error, the copy is refitted, reusing its likelihood stage).
    bases : tuple of str
        Keys (``Model/stream``) of the models it stacks: fitted first, at the same fold and m,
        and handed to ``build`` (the explicit edges of the run's task graph, ``FitTask``).
    default : bool
        Whether a run without a ``models`` selection includes it (False: only when named).
    """

    name: str
    stream: str
    inputs: tuple[str, ...]
    family: Family
    window: int
    build: Callable[[int, dict[str, Any]], Predictor]
    fit_once: bool = False
    bases: tuple[str, ...] = ()
    default: bool = True

    @property
    def key(self) -> str:
        return f"{self.name}/{self.stream}"


#: The stream columns each stream label reads: ``both`` is the paper's pair (ψ_vis, ψ_kin);
#: ``vis+fk`` pairs vision with the FK-geometric estimate (an all-classical pipeline).
STREAM_INPUTS = {
    "vis": ("vis",),
    "kin": ("kin",),
    "fk": ("fk",),
    "both": ("vis", "kin"),
    "vis+fk": ("vis", "fk"),
}


def _classical(name: str, stream: str, make: Callable[[int, str], Predictor]) -> ModelSpec:
    """A filter's spec; ``make(m, objective)`` builds it with the run's ``fit_objective``
    (``context["fit_objective"]``, ``"likelihood"`` where the context has none)."""
    inputs = STREAM_INPUTS.get(stream, (stream,))  # a declared single stream reads its own column
    return ModelSpec(
        name,
        stream,
        inputs,
        Family.CLASSICAL,
        1,
        lambda m, ctx: make(m, ctx.get("fit_objective", "likelihood")),
        fit_once=True,
    )


def default_specs(context: dict[str, Any]) -> tuple[list[ModelSpec], dict[str, str]]:
    """Every model of a default run, and those that could not be built with the reason.

    ``context`` carries the run settings the builders read (``preset``, ``seed``, ``device``,
    ``fit_objective``, ``fps``, ``max_lookahead``, ``per_frame_delay``) and, for an ensemble,
    ``bases``. The multi-horizon encoders ``EncoderMH`` on ψ_vis and ψ_kin, trained once for the
    horizons 1 … M (M = ``max_lookahead``), are part of a default run only when it is scored at
    each frame's delay (``per_frame_delay``, ``evaluation.delay_eval``); otherwise when named.
    The encoders' windows r are the paper's (10 frames on ψ_vis, 20 on ψ_kin), fixed here, not
    read from the context.
    """
    specs: list[ModelSpec] = []
    missing: dict[str, str] = {}
    try:
        from estimators import (
            IMMConfig,
            IMMFusion,
            IMMPredictor,
            KalmanConfig,
            KalmanFusion,
            KalmanPredictor,
            MotionModel,
            Persistence,
        )
    except ImportError as exc:  # pragma: no cover - the estimators are part of the project
        missing["classical filters"] = f"estimators not importable ({exc})"
    else:
        from evaluation.streams import STREAM_SOURCES

        def kc(objective: str) -> KalmanConfig:
            return KalmanConfig(fit_objective=objective)

        def ic(objective: str) -> IMMConfig:
            return IMMConfig(fit_objective=objective)

        def idc(objective: str) -> IMMConfig:
            return IMMConfig.damped(fit_objective=objective)

        for stream in STREAM_SOURCES:  # every declared single stream
            specs += [
                _classical("Persistence", stream, lambda m, o: Persistence(lookahead=m)),
                _classical("KalmanCV", stream, lambda m, o: KalmanPredictor(MotionModel.CV, lookahead=m, config=kc(o))),
                _classical("KalmanCA", stream, lambda m, o: KalmanPredictor(MotionModel.CA, lookahead=m, config=kc(o))),
                _classical("IMM", stream, lambda m, o: IMMPredictor(lookahead=m, config=ic(o))),
                _classical("IMMDamped", stream, lambda m, o: IMMPredictor(lookahead=m, config=idc(o))),
            ]
        for stream in ("both", "vis+fk"):
            specs += [
                _classical("KalmanFusion", stream, lambda m, o: KalmanFusion(lookahead=m, config=kc(o))),
                _classical("IMMFusion", stream, lambda m, o: IMMFusion(lookahead=m, config=ic(o))),
                _classical("IMMFusionDamped", stream, lambda m, o: IMMFusion(lookahead=m, config=idc(o))),
            ]
    learned, why = _learned_specs(context)
    specs += learned
    missing.update(why)
    return specs, missing


def _stacking_spec(
    name: str,
    keys: tuple[tuple[str, str], ...],
    window: int,
    stacking: Callable[[tuple[tuple[str, str], ...], str], Callable[[int, dict[str, Any]], Predictor]],
) -> ModelSpec:
    """A stacking ensemble on ``both`` of the bases ``keys`` ((Model/stream, stream) each)."""
    return ModelSpec(
        name, "both", ("vis", "kin"), Family.LEARNED, window, stacking(keys, name), bases=tuple(k for k, _ in keys)
    )


def _learned_specs(context: dict[str, Any]) -> tuple[list[ModelSpec], dict[str, str]]:
    """The paper's encoders and stacking ensemble, and a stacking of encoders with filters.

    The ensembles reuse the bases the runner has already fitted at the same fold and lookahead
    (their ``ModelSpec.bases``, handed over as ``context["bases"]``), so each network is trained
    once per m; their weights are fitted on the bases' predictions on the validation part, never
    on the bases' training data.
    """
    try:
        from models import EncoderPredictor, Preset, StackingEnsemble, preset_config
    except ImportError as exc:  # pragma: no cover - the models are part of the project
        return [], {"learned models": f"models not importable ({exc})"}
    preset = Preset(context.get("preset", "standard"))
    seed = int(context.get("seed", 0))
    device = context.get("device", "cpu")
    windows = {"vis": 10, "kin": 20}  # the paper's r per modality

    def encoder(stream: str) -> Callable[[int, dict[str, Any]], Predictor]:
        def build(m: int, ctx: dict[str, Any]) -> Predictor:
            cfg = preset_config(preset, "encoder", seed=seed, progress=False, device=device)
            return EncoderPredictor(window=windows[stream], lookahead=m, train_config=cfg)

        return build

    def stacking(keys: tuple[tuple[str, str], ...], name: str) -> Callable[[int, dict[str, Any]], Predictor]:
        def build(m: int, ctx: dict[str, Any]) -> Predictor:
            bases = []
            for key, stream in keys:
                fitted = ctx.get("bases", {}).get(key)
                if fitted is None:
                    raise ValueError(f"{name} needs {key} fitted at m={m} (it was not run)")
                bases.append((fitted, stream))
            return StackingEnsemble(bases, bias=False, fit_bases=False, name=name)

        return build

    def multi_horizon(stream: str, top: int) -> Callable[[int, dict[str, Any]], Predictor]:
        def build(m: int, ctx: dict[str, Any]) -> Predictor:
            from models import MultiHorizonEncoderPredictor

            cfg = preset_config(preset, "encoder", seed=seed, progress=False, device=device)
            fps = float(ctx.get("fps", 30.0))
            return MultiHorizonEncoderPredictor(
                window=windows[stream], max_lookahead=top, lookahead=m, train_config=cfg, fps=fps
            )

        return build

    specs = [
        ModelSpec("Encoder", "vis", ("vis",), Family.LEARNED, windows["vis"], encoder("vis")),
        ModelSpec("Encoder", "kin", ("kin",), Family.LEARNED, windows["kin"], encoder("kin")),
        _stacking_spec("StackingEnsemble", (("Encoder/vis", "vis"), ("Encoder/kin", "kin")), windows["kin"], stacking),
        _stacking_spec(
            "StackingMixed",
            (("Encoder/vis", "vis"), ("Encoder/kin", "kin"), ("IMM/vis", "vis"), ("IMM/kin", "kin")),
            windows["kin"],
            stacking,
        ),
    ]
    top = int(context.get("max_lookahead", 10))  # one network for every horizon up to M
    wanted = bool(context.get("per_frame_delay", False))  # by default only in a run at each frame's delay
    specs += [
        ModelSpec(
            "EncoderMH", st, (st,), Family.LEARNED, windows[st], multi_horizon(st, top), fit_once=True, default=wanted
        )
        for st in ("vis", "kin")
    ]
    return specs, {}
