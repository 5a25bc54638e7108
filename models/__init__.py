"""The paper's learned models and their input pipeline (torch; imported lazily).

The pipeline (sliding windows, min-max scaling) is here; the networks and the one training
function come with the learned-models issue.
"""

from models.pipeline import MinMaxScaler, sliding_windows

__all__ = ["MinMaxScaler", "sliding_windows"]
