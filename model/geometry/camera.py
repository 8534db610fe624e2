"""Camera conventions shared by the network, the losses, the data and the service.

The network predicts, per view, a weak-perspective camera ``(s, tx, ty)`` in the normalised
coordinates of the square crop (x, y in about [-0.5, 0.5]). It is read as a perspective camera
with focal ``FOCAL_LENGTH_PX`` at a ``CROP_SIZE_PX`` crop, identity rotation (the view's
rotation lives in its root orientation) and translation ``(tx, ty, 2 f / (crop * s))``, exactly
as HMR2.0 and the official U-HMR code do.

Two ways to express that camera in the full image:
- exact: the crop is a similarity of the image, so the same translation with focal
  ``f * box_size / crop`` and principal point at the box centre reproduces the crop projection
  bit for bit (`crop_intrinsics_in_full_image`);
- CLIFF eq. 1 (4D-Humans' ``cam_crop_to_full``): a fixed full-image focal and principal point at
  the image centre, with the translation re-solved (`cam_crop_to_full`). Use it for a realistic
  full-image camera.
"""

import torch

FOCAL_LENGTH_PX = 5000.0  # focal length in pixels of a CROP_SIZE_PX crop
CROP_SIZE_PX = 256  # side of the square crop the focal length refers to
_EPS = 1e-9  # the official code's guard against s = 0


def perspective_projection(
    points: torch.Tensor,
    translation: torch.Tensor,
    focal_length: torch.Tensor | float,
    camera_center: torch.Tensor | None = None,
    rotation: torch.Tensor | None = None,
) -> torch.Tensor:
    """Pinhole projection ``x = f (R X + t)_xy / (R X + t)_z + c``.

    Args:
        points: (..., J, 3) points, metres.
        translation: (..., 3) camera translation, metres.
        focal_length: (..., 2) or a scalar, in the units of the output.
        camera_center: (..., 2) principal point; zero when None.
        rotation: (..., 3, 3); identity when None.

    Returns:
        (..., J, 2) projected points.
    """
    if rotation is not None:
        points = points @ rotation.transpose(-1, -2)
    points = points + translation.unsqueeze(-2)
    xy = points[..., :2] / points[..., 2:3]
    if isinstance(focal_length, torch.Tensor):
        xy = xy * focal_length.unsqueeze(-2)
    else:
        xy = xy * focal_length
    if camera_center is not None:
        xy = xy + camera_center.unsqueeze(-2)
    return xy


def project_to_crop(points: torch.Tensor, cam_t: torch.Tensor) -> torch.Tensor:
    """Project camera-frame points into normalised crop coordinates (about [-0.5, 0.5]).

    Args:
        points: (..., J, 3) points in the view's body-aligned frame, metres.
        cam_t: (..., 3) translation from `weak_cam_to_translation`.

    Returns:
        (..., J, 2) normalised crop coordinates: crop pixels / CROP_SIZE_PX - 0.5.
    """
    return perspective_projection(points, cam_t, FOCAL_LENGTH_PX / CROP_SIZE_PX)


def weak_cam_to_translation(
    cam: torch.Tensor,
    focal_length_px: float = FOCAL_LENGTH_PX,
    crop_size_px: float = CROP_SIZE_PX,
) -> torch.Tensor:
    """Weak-perspective ``(s, tx, ty)`` (..., 3) -> translation ``(tx, ty, 2f/(crop s))``."""
    s, tx, ty = cam.unbind(-1)
    tz = 2.0 * focal_length_px / (crop_size_px * s + _EPS)
    return torch.stack([tx, ty, tz], dim=-1)


def translation_to_weak_cam(
    cam_t: torch.Tensor,
    focal_length_px: float = FOCAL_LENGTH_PX,
    crop_size_px: float = CROP_SIZE_PX,
) -> torch.Tensor:
    """Inverse of `weak_cam_to_translation`: (..., 3) translation -> (..., 3) ``(s, tx, ty)``."""
    tx, ty, tz = cam_t.unbind(-1)
    s = 2.0 * focal_length_px / (crop_size_px * tz)
    return torch.stack([s, tx, ty], dim=-1)


def full_image_focal(
    image_size: torch.Tensor,
    focal_length_px: float = FOCAL_LENGTH_PX,
    crop_size_px: float = CROP_SIZE_PX,
) -> torch.Tensor:
    """4D-Humans' full-image focal: ``f / crop * max(W, H)``. image_size: (..., 2) as (W, H)."""
    return focal_length_px / crop_size_px * image_size.max(dim=-1).values


def cam_crop_to_full(
    cam: torch.Tensor,
    box_center: torch.Tensor,
    box_size: torch.Tensor,
    image_size: torch.Tensor,
    focal_length: torch.Tensor,
) -> torch.Tensor:
    """CLIFF eq. 1: the crop's weak-perspective camera as a full-image translation.

    Args:
        cam: (..., 3) weak-perspective ``(s, tx, ty)`` of the crop.
        box_center: (..., 2) centre of the square crop box, full-image pixels.
        box_size: (...) side of the square crop box, full-image pixels.
        image_size: (..., 2) as (W, H), pixels.
        focal_length: (...) full-image focal length, pixels (see `full_image_focal`).

    Returns:
        (..., 3) translation for a camera with that focal and principal point at the image
        centre, metres.
    """
    s, tx, ty = cam.unbind(-1)
    bs = box_size * s + _EPS
    tz = 2.0 * focal_length / bs
    full_tx = tx + 2.0 * (box_center[..., 0] - image_size[..., 0] / 2.0) / bs
    full_ty = ty + 2.0 * (box_center[..., 1] - image_size[..., 1] / 2.0) / bs
    return torch.stack([full_tx, full_ty, tz], dim=-1)


def cam_full_to_crop(
    full_t: torch.Tensor,
    box_center: torch.Tensor,
    box_size: torch.Tensor,
    image_size: torch.Tensor,
    focal_length: torch.Tensor,
) -> torch.Tensor:
    """Inverse of `cam_crop_to_full`: a full-image translation (..., 3) -> the crop's
    weak-perspective ``(s, tx, ty)`` (..., 3); same arguments."""
    full_tx, full_ty, tz = full_t.unbind(-1)
    bs = 2.0 * focal_length / tz  # box_size * s
    s = bs / box_size
    tx = full_tx - 2.0 * (box_center[..., 0] - image_size[..., 0] / 2.0) / bs
    ty = full_ty - 2.0 * (box_center[..., 1] - image_size[..., 1] / 2.0) / bs
    return torch.stack([s, tx, ty], dim=-1)


def intrinsics_matrix(focal_length: torch.Tensor, camera_center: torch.Tensor) -> torch.Tensor:
    """K (..., 3, 3) from focal (...) or (..., 2) and principal point (..., 2), pixels."""
    if focal_length.shape[-1:] != (2,) or focal_length.dim() < camera_center.dim():
        focal_length = torch.stack([focal_length, focal_length], dim=-1)
    k = torch.zeros(*camera_center.shape[:-1], 3, 3, dtype=camera_center.dtype,
                    device=camera_center.device)
    k[..., 0, 0] = focal_length[..., 0]
    k[..., 1, 1] = focal_length[..., 1]
    k[..., :2, 2] = camera_center
    k[..., 2, 2] = 1.0
    return k


def crop_intrinsics_in_full_image(
    box_center: torch.Tensor,
    box_size: torch.Tensor,
    focal_length_px: float = FOCAL_LENGTH_PX,
    crop_size_px: float = CROP_SIZE_PX,
) -> torch.Tensor:
    """The exact full-image intrinsics (..., 3, 3) of the crop camera.

    The crop maps the square box (centre c, side b) onto CROP_SIZE_PX pixels, a similarity, so
    the crop camera seen in full-image pixels has focal ``f b / crop`` and principal point c, with
    the crop translation unchanged.
    """
    focal = focal_length_px * box_size / crop_size_px
    return intrinsics_matrix(focal, box_center)
