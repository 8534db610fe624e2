"""Multi-view refinement: fit the shared body and each view's camera to 2D keypoints.

`KeypointRefiner(body, regressor, RefineConfig()).refine(...)` takes the network's estimate
(betas, body pose, per-view root orientation and full-image camera) and per-view 2D targets
with confidences, and returns a `Refinement` (see `model.refine.fit`). It knows nothing of
where the targets come from: the (K, M) regressor maps the body's vertices to them.
"""

from model.refine.config import RefineConfig
from model.refine.fit import NOT_IMPROVED, REFINED, TOO_FEW_KEYPOINTS, KeypointRefiner, Refinement

__all__ = [
    "NOT_IMPROVED",
    "REFINED",
    "TOO_FEW_KEYPOINTS",
    "KeypointRefiner",
    "RefineConfig",
    "Refinement",
]
