"""Predictors of the object angle ψ: the one interface, and the classical filters behind it.

>>> from estimators import Series, Predictor
"""

from estimators.interface import BasePredictor, NotFittedError, Predictor, Series, Stream

__all__ = ["BasePredictor", "NotFittedError", "Predictor", "Series", "Stream"]
