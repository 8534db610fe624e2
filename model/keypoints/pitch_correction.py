"""BlazePose's view-dependent bias, undone: a per-point 2D shift that depends on the camera's pitch.

Seen from above, BlazePose draws the body as if seen more from the front (its torso longer in
the image than the true one: `bench/results/refinement.md`). `assets/pitch_correction.npz`
holds, for each point of the joint map, a shift in the view's body-aligned image frame, in
units of the view's size (the person's crop side), linear in features of the body's
orientation in that camera (`features`): with the body's up axis ``u`` and forward axis ``f``
in the camera frame (OpenCV: z forward), ``t = -u_z`` (the sine of the camera's height above
the body's horizon: 0 level, 1 straight above the head) and ``f_z``; the features are
``(1, t, t^2, f_z, t f_z)``. The frame's "up" is ``u``'s image direction, its "side" that
turned by +90 deg. The refinement knows ``u`` and ``f`` from the network's root orientation
of each view; `correct` moves the points before the fit reads them.

Fitted on the project's own renders of a rig that is none of the test rigs
(`python -m model.keypoints.build_pitch_correction`; how and with which numbers:
`assets/PITCH_CORRECTION.md`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

PITCH_CORRECTION_PATH = Path(__file__).resolve().parent / "assets" / "pitch_correction.npz"
NUM_FEATURES = 5
_TORSO = ("left_shoulder", "right_shoulder", "left_hip", "right_hip")


def features(global_orient: torch.Tensor) -> torch.Tensor:
    """(..., 5) ``(1, t, t^2, f_z, t f_z)`` of root orientations (..., 3, 3) in the camera."""
    t = -global_orient[..., 2, 1]
    fz = global_orient[..., 2, 2]
    return torch.stack([torch.ones_like(t), t, t * t, fz, t * fz], dim=-1)


def image_frame(global_orient: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., 2) unit "side" and "up" directions in the image of root orientations (..., 3, 3):
    up along the body's up axis as the image sees it (image up where it is seen end-on)."""
    up = global_orient[..., :2, 1]
    norm = up.norm(dim=-1, keepdim=True)
    fallback = torch.tensor([0.0, -1.0], dtype=up.dtype).expand_as(up)
    up = torch.where(norm > 1e-6, up / norm.clamp_min(1e-6), fallback)
    side = torch.stack([-up[..., 1], up[..., 0]], dim=-1)
    return side, up


def relative_points(points: torch.Tensor, confidence: torch.Tensor, side: torch.Tensor,
                    up: torch.Tensor, size: torch.Tensor, torso: torch.Tensor,
                    min_confidence: float = 0.3) -> torch.Tensor:
    """(..., K, 2) each point's (side, up) place from the view's centre, in view sizes.

    The centre is the mean of the confident torso points (`torso`, (K,) bool) where all four
    are confident, else of all confident points (the points' mean where none is)."""
    ok = confidence >= min_confidence
    all_torso = (ok & torso).sum(dim=-1, keepdim=True) == int(torso.sum())
    use = torch.where(all_torso, ok & torso, ok)
    use = torch.where(use.any(dim=-1, keepdim=True), use, torch.ones_like(use))
    w = use.to(points.dtype)[..., None]
    centre = (points * w).sum(dim=-2, keepdim=True) / w.sum(dim=-2, keepdim=True)
    rel = (points - centre) / size.to(points.dtype)[..., None, None]
    return torch.stack([(rel * side[..., None, :]).sum(-1), (rel * up[..., None, :]).sum(-1)],
                       dim=-1)


def point_features(global_orient: torch.Tensor, relative: torch.Tensor | None) -> torch.Tensor:
    """(..., K, F) each point's features: `features` (F = 5), times (1, side, up) of its
    `relative` place where given (F = 15)."""
    phi = features(global_orient)[..., None, :]  # (..., 1, 5)
    if relative is None:
        return phi
    one = torch.ones_like(relative[..., :1])
    rel = torch.cat([one, relative], dim=-1)  # (..., K, 3)
    return (rel[..., :, None] * phi[..., None, :]).flatten(-2)


@dataclass(frozen=True)
class PitchCorrection:
    """Per point of the joint map: coefficients (K, 2, 5) of its (side, up) shift, view sizes.

    Attributes:
        indices: (K,) the BlazePose points, as `JointMap.indices`.
        coefficients: (K, 2, F) float64, shift_c = coefficients[k, c] . point_features;
            F = 5: by the view's orientation alone, F = 15: also by the point's place.
        torso: (K,) bool, the four torso points (the centre of `relative_points`).
    """

    indices: tuple[int, ...]
    coefficients: torch.Tensor
    torso: torch.Tensor

    def shift(self, global_orient: torch.Tensor, size: torch.Tensor,
              points: torch.Tensor | None = None, confidence: torch.Tensor | None = None
              ) -> torch.Tensor:
        """(..., K, 2) the shift in image pixels of views with root orientations (..., 3, 3)
        and sizes (...) in pixels; the points (..., K, 2) and confidences (..., K) are needed
        where the shift depends on the points' places (F = 15)."""
        go = global_orient.to(torch.float64)
        side, up = image_frame(go)  # (..., 2)
        relative = None
        if self.coefficients.shape[-1] > NUM_FEATURES:
            if points is None or confidence is None:
                raise ValueError("this correction needs the points and their confidences")
            relative = relative_points(points.to(torch.float64), confidence, side, up, size,
                                       self.torso)
        phi = point_features(go, relative)  # (..., K or 1, F)
        side_up = torch.einsum("kcf,...kf->...kc", self.coefficients, phi.expand(
            *phi.shape[:-2], self.coefficients.shape[0], phi.shape[-1]))  # (..., K, 2)
        px = side_up[..., 0:1] * side[..., None, :] + side_up[..., 1:2] * up[..., None, :]
        return px * size.to(torch.float64)[..., None, None]

    def correct(self, points: torch.Tensor, global_orient: torch.Tensor, size: torch.Tensor,
                confidence: torch.Tensor | None = None, strength: float = 1.0) -> torch.Tensor:
        """Points (..., K, 2) in pixels moved by `strength` x their view's shift."""
        return points + strength * self.shift(global_orient, size, points, confidence).to(points)


def load_pitch_correction(path: str | Path = PITCH_CORRECTION_PATH) -> PitchCorrection:
    """Read the correction written by `build_pitch_correction`."""
    with np.load(path) as f:
        coefficients = np.asarray(f["coefficients"], np.float64)
        indices = tuple(int(i) for i in f["indices"])
    if coefficients.shape[:2] != (len(indices), 2) or coefficients.shape[2] not in (
            NUM_FEATURES, 3 * NUM_FEATURES):
        raise ValueError(f"{path}: coefficients {coefficients.shape}, expected "
                         f"({len(indices)}, 2, {NUM_FEATURES} or {3 * NUM_FEATURES})")
    return PitchCorrection(indices, torch.from_numpy(coefficients), torso_rows(indices))


def torso_rows(indices: tuple[int, ...]) -> torch.Tensor:
    """(K,) bool: which of the BlazePose points `indices` are the four torso points."""
    from model.keypoints.joint_map import BLAZEPOSE_NAMES

    return torch.tensor([BLAZEPOSE_NAMES[p] in _TORSO for p in indices])
