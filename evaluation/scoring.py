"""The scoring rule (docs/architecture.md, "Scoring rule"): which samples every model is scored on.

For lookahead m, in each test session, the prediction made at frame n (of ψ[n + m]) is scored
for n = W − 1 … N − 1 − m where ψ[n + m] is finite and each stream used in the run has had a
finite observation at or before n. W is the longest input window of any model in the run. The
set depends on the session, the streams and (W, m) only — never on a model — so every model is
scored on the same samples.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from estimators.interface import aligned_targets  # the one alignment, shared with the models

__all__ = ["aligned_targets", "scored_mask"]


def scored_mask(psi: ArrayLike, z: ArrayLike, window: int, lookahead: int) -> NDArray[np.bool_]:
    """Frames n whose prediction is scored, shape (N,) bool.

    Parameters
    ----------
    psi : array_like, shape (N,)
        Reference ψ of the session (rad; NaN = no reference).
    z : array_like, shape (N,) or (N, k)
        Every observation stream used in the run (NaN = missing).
    window : int
        W ≥ 1, the longest input window of the run.
    lookahead : int
        m ≥ 0.
    """
    psi = np.asarray(psi, dtype=np.float64)
    obs = np.asarray(z, dtype=np.float64)
    if obs.ndim == 1:
        obs = obs[:, None]  # (N,) -> (N, 1)
    n = psi.shape[0]
    if obs.shape[0] != n:
        raise ValueError(f"streams have {obs.shape[0]} frames, psi {n}")
    if window < 1 or lookahead < 0:
        raise ValueError(f"need window >= 1 and lookahead >= 0, got {window}, {lookahead}")
    mask = np.zeros(n, dtype=bool)
    last = n - 1 - lookahead
    if last < window - 1:
        return mask
    mask[window - 1 : last + 1] = True
    # psi[n + m] finite
    target_ok = np.zeros(n, dtype=bool)
    target_ok[: n - lookahead] = np.isfinite(psi[lookahead:])
    # every stream has had a finite observation at or before n
    seen = np.all(np.maximum.accumulate(np.isfinite(obs), axis=0), axis=1)  # (N,)
    return mask & target_ok & seen
