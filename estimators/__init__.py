"""Predictors of the object angle ψ: the one interface, and the classical filters behind it.

>>> from estimators import Series, Predictor
>>> from estimators import Persistence, KalmanPredictor, IMMPredictor, MotionModel
>>> from estimators import IMMConfig, DAMPED_MODES   # IMMConfig.damped(): hold / damped
>>> from estimators import load_predictor   # any saved predictor: filter, network, composite
"""

from estimators._common import FilterTrace
from estimators._fitting import FitBoundWarning, FitWarning
from estimators._models import Backend, FitObjective, MotionModel
from estimators.checks import check_predictor
from estimators.fusion import IMMFusion, KalmanFusion
from estimators.imm import DAMPED_MODES, IMMConfig, IMMPredictor
from estimators.interface import (
    MAX_ABS_OBSERVATION,
    BasePredictor,
    NotFittedError,
    Predictor,
    Series,
    Stream,
)
from estimators.kalman import KalmanConfig, KalmanPredictor
from estimators.persistence import Persistence
from estimators.saving import load_predictor, register_format
from estimators.vision import ArucoAngleEstimator, VisionError

# the filter file format registers its loader with estimators.saving, and its writer and reader
# with estimators._common for the filters' save / load (after the filters exist)
from estimators import _filter_file  # noqa: F401  # isort: skip

__all__ = [
    "DAMPED_MODES",
    "MAX_ABS_OBSERVATION",
    "ArucoAngleEstimator",
    "Backend",
    "BasePredictor",
    "FilterTrace",
    "FitBoundWarning",
    "FitObjective",
    "FitWarning",
    "IMMConfig",
    "IMMFusion",
    "IMMPredictor",
    "KalmanConfig",
    "KalmanFusion",
    "KalmanPredictor",
    "MotionModel",
    "NotFittedError",
    "Persistence",
    "Predictor",
    "Series",
    "Stream",
    "VisionError",
    "check_predictor",
    "load_predictor",
    "register_format",
]
