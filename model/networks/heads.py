"""CPE (per-view camera head) and the U-HMR head (CPE + AVF), Table 1 variant (d).

Both take the padded per-view feature maps ``(B, V, C, h, w)`` and ``view_mask (B, V)``;
padded views are never read: CPE runs on the real views only, and AVF's cross-attention masks
their tokens. Every regressor is residual on the mean parameters (`MeanParams`).
"""

from dataclasses import dataclass

import torch
from einops import rearrange
from torch import nn

from model.config import CAMERA_ACTIVATIONS, CameraHeadConfig, DecoderConfig, PositionConfig
from model.geometry.rotation import rot6d_to_matrix
from model.networks.decoder import TransformerDecoder
from model.networks.errors import NetworkConfigError
from model.networks.mean_params import NUM_BODY_JOINTS, MeanParams
from model.networks.position import MultiViewPositionEmbedding

POSE_6D = 6 * NUM_BODY_JOINTS  # 138


@dataclass
class HeadOutput:
    """What every head returns; padded views hold identity rotations and zero cameras."""

    body_pose: torch.Tensor  # (B, 23, 3, 3) shared by all views
    betas: torch.Tensor  # (B, 10)
    global_orient: torch.Tensor  # (B, V, 3, 3) root orientation in each view's camera frame
    cam: torch.Tensor  # (B, V, 3) weak-perspective (s, tx, ty)


def scatter_views(values: torch.Tensor, view_mask: torch.Tensor,
                  fill: torch.Tensor | None = None) -> torch.Tensor:
    """Put per-real-view rows back into a padded (B, V, ...) tensor.

    Args:
        values: (N_real, ...) rows in ``view_mask``'s row-major order of True entries.
        view_mask: (B, V) bool.
        fill: (...) value at padded views; zeros when None.

    Returns:
        (B, V, ...).
    """
    shape = (*view_mask.shape, *values.shape[1:])
    if fill is None:
        out = values.new_zeros(shape)
    else:
        out = fill.to(values).expand(shape).clone()
    out[view_mask] = values
    return out


def body_output(body_pose_6d: torch.Tensor, betas: torch.Tensor, orient_6d: torch.Tensor,
                cam: torch.Tensor, view_mask: torch.Tensor) -> HeadOutput:
    """6D regressions -> `HeadOutput`.

    Args:
        body_pose_6d: (B, 138); betas: (B, 10).
        orient_6d: (N_real, 6) and cam: (N_real, 3), one row per real view.
        view_mask: (B, V) bool.
    """
    b = body_pose_6d.shape[0]
    body_pose = rot6d_to_matrix(body_pose_6d.reshape(b, NUM_BODY_JOINTS, 6))
    eye = torch.eye(3, dtype=orient_6d.dtype, device=orient_6d.device)
    return HeadOutput(body_pose=body_pose, betas=betas,
                      global_orient=scatter_views(rot6d_to_matrix(orient_6d), view_mask, eye),
                      cam=scatter_views(cam, view_mask))


class CameraHead(nn.Module):
    """CPE: one MLP shared by all views, pooled feature -> root orientation (6D) and camera.

    ``fc1 -> Dropout -> fc2 -> Dropout`` with no activation between (as SPIN's regressor and
    the official code), then two linear readouts residual on the mean root and mean camera.
    ``config.activation = "gelu"`` puts a GELU after fc1 and after fc2 (the paper says MLP; the
    official one is affine, so each view's root orientation is linear in its pooled feature).

    Args:
        channels: feature channels C.
        config: hidden width and dropout.
        mean: mean parameters (only the root orientation and camera are used).
    """

    def __init__(self, channels: int, config: CameraHeadConfig, mean: MeanParams) -> None:
        super().__init__()
        self.fc1 = nn.Linear(channels, config.hidden_dim)
        self.fc2 = nn.Linear(config.hidden_dim, config.hidden_dim)
        self.dropout = nn.Dropout(config.dropout)
        if config.activation not in CAMERA_ACTIVATIONS:
            raise NetworkConfigError(f"unknown camera activation {config.activation!r}; use one "
                                     f"of {CAMERA_ACTIVATIONS}")
        self.act: nn.Module = nn.GELU() if config.activation == "gelu" else nn.Identity()
        self.dec_orient = nn.Linear(config.hidden_dim, 6)
        self.dec_cam = nn.Linear(config.hidden_dim, 3)
        self.register_buffer("init_global_orient", mean.global_orient_6d.reshape(1, 6).clone())
        self.register_buffer("init_cam", mean.cam.reshape(1, 3).clone())

    def forward(self, pooled: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, C) pooled features of N views -> orientation (N, 6) SPIN 6D, camera (N, 3)."""
        hidden = self.dropout(self.act(self.fc2(self.dropout(self.act(self.fc1(pooled))))))
        orient_6d = self.dec_orient(hidden) + self.init_global_orient
        cam = self.dec_cam(hidden) + self.init_cam
        return orient_6d, cam


def pooled_real_views(features: torch.Tensor, view_mask: torch.Tensor) -> torch.Tensor:
    """(B, V, C, h, w) -> (N_real, C): each real view's spatial mean (the official avgpool)."""
    return features[view_mask].mean(dim=(-2, -1))


def view_tokens(features: torch.Tensor, view_mask: torch.Tensor,
                position: MultiViewPositionEmbedding | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Features (+ position embedding) as decoder context.

    Returns:
        context (B, V*h*w, C), view-major then row-major; context_mask (B, V*h*w) bool.
    """
    _, _, _, h, w = features.shape
    if position is not None:
        features = features + position(view_mask, h, w)
    context = rearrange(features, "b v c h w -> b (v h w) c")
    context_mask = view_mask.repeat_interleave(h * w, dim=1)  # (B, V*h*w)
    return context, context_mask


class UHMRHead(nn.Module):
    """U-HMR's head, variant (d): CPE per view + AVF (PE + decoder with one SMPL query).

    Args:
        channels: feature channels C of the backbone (the decoder's context width).
        decoder: decoder sizes.
        position: position-embedding settings.
        camera: CPE sizes.
        mean: mean parameters.
    """

    def __init__(self, channels: int, decoder: DecoderConfig, position: PositionConfig,
                 camera: CameraHeadConfig, mean: MeanParams) -> None:
        super().__init__()
        self.camera = CameraHead(channels, camera, mean)
        self.position = (MultiViewPositionEmbedding(channels, position)
                         if position.enabled else None)
        self.decoder = TransformerDecoder(decoder, channels, num_queries=1)
        self.dec_pose = nn.Linear(decoder.dim, POSE_6D)
        self.dec_shape = nn.Linear(decoder.dim, 10)
        self.register_buffer("init_body_pose", mean.body_pose_6d.reshape(1, POSE_6D).clone())
        self.register_buffer("init_betas", mean.betas.reshape(1, 10).clone())

    def forward(self, features: torch.Tensor, view_mask: torch.Tensor) -> HeadOutput:
        """Regress body and cameras.

        Args:
            features: (B, V, C, h, w) per-view feature maps (padded views are not read).
            view_mask: (B, V) bool, at least one True per sample.

        Returns:
            `HeadOutput`.
        """
        orient_6d, cam = self.camera(pooled_real_views(features, view_mask))
        context, context_mask = view_tokens(features, view_mask, self.position)
        token = self.decoder(context, context_mask)[:, 0]  # (B, D)
        body_pose_6d = self.dec_pose(token) + self.init_body_pose
        betas = self.dec_shape(token) + self.init_betas
        return body_output(body_pose_6d, betas, orient_6d, cam, view_mask)
