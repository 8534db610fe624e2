"""The U-HMR network: a shared per-view backbone and one of the Table 1 heads.

`UHMR.forward` takes a padded batch of any mix of view counts: the backbone runs only on the
real views (gathered into one (N_real, 3, H, W) batch and scattered back), CPE runs per real
view, and AVF's cross-attention masks padded views' tokens, each sample's position embedding
using its own view count. A sample's outputs therefore do not depend on its batch companions
(up to float rounding; tested at 1e-5).

View order: cameras are per view and only depend on that view's image. The body output of
U-HMR depends on the order of a sample's views *only* through the position embedding: the
k-th real view (in mask order) gets the view embedding of k/N * 2 pi; cross-attention itself
is a set operation. So permuting the views equals keeping them and permuting their view
embeddings, and with ``PositionConfig(enabled=False)`` the body output is order invariant.
"""

from dataclasses import dataclass

import torch
from torch import nn

from model.config import HEAD_KINDS, UHMRConfig
from model.geometry.camera import weak_cam_to_translation
from model.networks.backbones import build_backbone, vit_crop_columns
from model.networks.errors import InputShapeError, NetworkConfigError, ViewCountError
from model.networks.heads import HeadOutput, UHMRHead
from model.networks.mean_params import MeanParams, load_mean_params
from model.networks.variants import AttentionMLPHead, CameraTokenHead, ConcatMLPHead


@dataclass
class UHMROutput:
    """Network outputs; per-view fields hold identity / zeros at padded views."""

    body_pose: torch.Tensor  # (B, 23, 3, 3) rotation matrices, shared by the views
    betas: torch.Tensor  # (B, 10)
    global_orient: torch.Tensor  # (B, V, 3, 3) root orientation in each view's camera frame
    cam: torch.Tensor  # (B, V, 3) weak-perspective (s, tx, ty), 256-pixel crop convention
    cam_t: torch.Tensor  # (B, V, 3) camera translation (tx, ty, 2f/(256 s)), metres


def build_head(config: UHMRConfig, channels: int,
               mean: MeanParams) -> UHMRHead | ConcatMLPHead | CameraTokenHead | AttentionMLPHead:
    """The head named by ``config.head``."""
    fixed_views = config.head in ("concat_mlp", "camera_tokens")
    if fixed_views and config.num_views < 1:
        raise NetworkConfigError(
            f"head {config.head!r} is built for one view count: set num_views >= 1")
    if not fixed_views and config.num_views != 0:
        raise NetworkConfigError(
            f"head {config.head!r} takes any view count: leave num_views at 0")
    if config.head == "uhmr":
        return UHMRHead(channels, config.decoder, config.position, config.camera, mean)
    if config.head == "concat_mlp":
        return ConcatMLPHead(channels, config.num_views, config.mlp, mean)
    if config.head == "camera_tokens":
        return CameraTokenHead(channels, config.num_views, config.decoder, config.position, mean)
    if config.head == "attention_mlp":
        return AttentionMLPHead(channels, config.mlp, config.camera, mean)
    raise NetworkConfigError(f"unknown head {config.head!r}; use one of {HEAD_KINDS}")


class UHMR(nn.Module):
    """Backbone + head.

    Args:
        config: the network; saved in checkpoints.
        mean: mean parameters; None reads ``config.mean_params_path`` (or the embedded
            default). Loading a checkpoint overwrites them with the stored buffers.
    """

    def __init__(self, config: UHMRConfig, mean: MeanParams | None = None) -> None:
        super().__init__()
        if config.image_size < 16:
            raise NetworkConfigError(f"image_size {config.image_size} is too small")
        self.config = config
        self.backbone = build_backbone(config.backbone, config.image_size)
        mean = mean if mean is not None else load_mean_params(config.mean_params_path)
        self.head = build_head(config, self.backbone.out_channels, mean)
        self._crop = (vit_crop_columns(config.image_size) if config.backbone.kind == "vit"
                      else (0, config.image_size))
        # set by the trainer (train.backbone_precision): the backbone runs under this autocast
        # dtype in training mode; evaluation and serving stay in the weights' dtype
        self.train_autocast: torch.dtype | None = None

    def _check_inputs(self, images: torch.Tensor, view_mask: torch.Tensor) -> None:
        s = self.config.image_size
        if images.dim() != 5 or images.shape[2] != 3 or tuple(images.shape[3:]) != (s, s):
            raise InputShapeError(
                f"images must be (B, V, 3, {s}, {s}) ImageNet-normalised crops, got "
                f"{tuple(images.shape)}")
        if not images.is_floating_point():
            raise InputShapeError(f"images must be floating point, got {images.dtype}")
        if view_mask.dtype != torch.bool or tuple(view_mask.shape) != tuple(images.shape[:2]):
            raise InputShapeError(
                f"view_mask must be a (B, V) = {tuple(images.shape[:2])} bool tensor, got "
                f"{tuple(view_mask.shape)} {view_mask.dtype}")
        if bool((view_mask.sum(dim=1) == 0).any()):
            raise ViewCountError("every sample needs at least one real view in view_mask")

    def features(self, images: torch.Tensor, view_mask: torch.Tensor) -> torch.Tensor:
        """Backbone features of the real views, padded back.

        Args:
            images: (B, V, 3, S, S) ImageNet-normalised, S = ``config.image_size``.
            view_mask: (B, V) bool.

        Returns:
            (B, V, C, h, w); zeros at padded views.
        """
        self._check_inputs(images, view_mask)
        start, stop = self._crop
        real = images[view_mask][..., start:stop]  # (N_real, 3, S, S') a ViT reads 3/4 columns
        autocast = self.training and self.train_autocast is not None
        with torch.autocast(real.device.type, dtype=self.train_autocast, enabled=autocast):
            feats: torch.Tensor = self.backbone(real)  # (N_real, C, h, w)
        feats = feats.to(images.dtype)  # the head runs in the input's precision
        out = feats.new_zeros(*view_mask.shape, *feats.shape[1:])
        out[view_mask] = feats
        return out

    def forward(self, images: torch.Tensor, view_mask: torch.Tensor) -> UHMROutput:
        """Reconstruct one body per sample and one camera per real view.

        Args:
            images: (B, V, 3, S, S) float32, ImageNet-normalised square crops,
                S = ``config.image_size``; padded views may hold anything.
            view_mask: (B, V) bool, True at real views; 1 or more per sample.

        Returns:
            `UHMROutput`; padded views have identity ``global_orient`` and zero ``cam`` and
            ``cam_t``.

        Raises:
            InputShapeError: wrong shapes or dtypes.
            ViewCountError: a sample without views, or (heads a, b) not the built view count.
        """
        return self.decode(self.features(images, view_mask), view_mask)

    def decode(self, features: torch.Tensor, view_mask: torch.Tensor) -> UHMROutput:
        """The head part of `forward`: padded features (B, V, C, h, w) -> `UHMROutput`."""
        out: HeadOutput = self.head(features, view_mask)
        cam_t = torch.where(view_mask[..., None], weak_cam_to_translation(out.cam),
                            torch.zeros_like(out.cam))
        return UHMROutput(body_pose=out.body_pose, betas=out.betas,
                          global_orient=out.global_orient, cam=out.cam, cam_t=cam_t)
