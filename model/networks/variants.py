"""The ablation heads of the paper's Table 1, (a) to (c); (d) is `heads.UHMRHead`.

Implemented as the paper describes them, without the official code's defects (reference §2.7):
- (a) `ConcatMLPHead`: the pooled features of the N views are concatenated (N*C) and one
  SPIN-style iterative MLP regresses body, N root orientations and N cameras. Tied to N.
- (b) `CameraTokenHead`: 1 body query + N camera queries in one decoder over all views'
  tokens (with the position embedding). The body is read from query 0 and view k's camera from
  query k (the official code read the body *and* view 0's camera from query 1). Tied to N.
- (c) `AttentionMLPHead`: CPE for the cameras; the body from an attention-weighted sum of the
  views' pooled features (per-channel softmax over the real views of Linear(f_v)) and a
  SPIN-style iterative MLP. Any view count.
The IEF iteration count of (a) and (c) is `MLPHeadConfig.iterations`; the official code
silently ran n_views iterations because it passed n_views into the iteration argument.
(a) and (b) raise `ViewCountError` for any other view count than the one they were built for.
"""

import torch
from torch import nn

from model.config import CameraHeadConfig, DecoderConfig, MLPHeadConfig, PositionConfig
from model.networks.decoder import TransformerDecoder
from model.networks.errors import ViewCountError
from model.networks.heads import (
    POSE_6D,
    CameraHead,
    HeadOutput,
    body_output,
    pooled_real_views,
    scatter_views,
    view_tokens,
)
from model.networks.mean_params import MeanParams
from model.networks.position import MultiViewPositionEmbedding


def check_view_count(view_mask: torch.Tensor, num_views: int, head: str) -> None:
    """Raise `ViewCountError` unless every sample has exactly `num_views` real views."""
    counts = view_mask.sum(dim=1)
    if bool((counts != num_views).any()):
        raise ViewCountError(
            f"head {head!r} was built for exactly {num_views} views, got samples with "
            f"{sorted(set(counts.tolist()))}; use the 'uhmr' or 'attention_mlp' head for "
            f"arbitrary view counts")


def _small_init(*layers: nn.Linear) -> None:
    """SPIN's init of residual readouts: start near the mean parameters."""
    for layer in layers:
        nn.init.xavier_uniform_(layer.weight, gain=0.01)


class _IterativeMLP(nn.Module):
    """SPIN's regressor trunk: fc1 -> Dropout -> fc2 -> Dropout (no activation)."""

    def __init__(self, in_dim: int, config: MLPHeadConfig) -> None:
        super().__init__()
        self.iterations = config.iterations
        self.fc1 = nn.Linear(in_dim, config.hidden_dim)
        self.fc2 = nn.Linear(config.hidden_dim, config.hidden_dim)
        self.dropout = nn.Dropout(config.dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        result: torch.Tensor = self.dropout(self.fc2(self.dropout(self.fc1(x))))
        return result


class ConcatMLPHead(nn.Module):
    """(a) Concatenated pooled features of exactly N views -> one IEF MLP for everything.

    Args:
        channels: feature channels C.
        num_views: the view count N it is built for.
        config: MLP sizes and IEF iterations.
        mean: mean parameters.
    """

    def __init__(self, channels: int, num_views: int, config: MLPHeadConfig,
                 mean: MeanParams) -> None:
        super().__init__()
        n = num_views
        self.num_views = n
        self.trunk = _IterativeMLP(n * channels + POSE_6D + 10 + 9 * n, config)
        h = config.hidden_dim
        self.dec_pose = nn.Linear(h, POSE_6D)
        self.dec_shape = nn.Linear(h, 10)
        self.dec_orient = nn.Linear(h, 6 * n)
        self.dec_cam = nn.Linear(h, 3 * n)
        _small_init(self.dec_pose, self.dec_shape, self.dec_orient, self.dec_cam)
        self.init_body_pose: torch.Tensor
        self.init_betas: torch.Tensor
        self.init_global_orient: torch.Tensor
        self.init_cam: torch.Tensor
        self.register_buffer("init_body_pose", mean.body_pose_6d.reshape(1, POSE_6D).clone())
        self.register_buffer("init_betas", mean.betas.reshape(1, 10).clone())
        self.register_buffer("init_global_orient", mean.global_orient_6d.repeat(n)[None].clone())
        self.register_buffer("init_cam", mean.cam.repeat(n)[None].clone())

    def forward(self, features: torch.Tensor, view_mask: torch.Tensor) -> HeadOutput:
        """features (B, V, C, h, w), view_mask (B, V) with exactly N True per sample."""
        check_view_count(view_mask, self.num_views, "concat_mlp")
        b = features.shape[0]
        pooled = pooled_real_views(features, view_mask).reshape(b, -1)  # (B, N*C) in view order
        pose = self.init_body_pose.expand(b, -1)
        betas = self.init_betas.expand(b, -1)
        orient = self.init_global_orient.expand(b, -1)
        cam = self.init_cam.expand(b, -1)
        for _ in range(self.trunk.iterations):
            hidden = self.trunk(torch.cat([pooled, pose, betas, orient, cam], dim=-1))
            pose = pose + self.dec_pose(hidden)
            betas = betas + self.dec_shape(hidden)
            orient = orient + self.dec_orient(hidden)
            cam = cam + self.dec_cam(hidden)
        return body_output(pose, betas, orient.reshape(-1, 6), cam.reshape(-1, 3), view_mask)


class CameraTokenHead(nn.Module):
    """(b) One body query and N camera queries in one decoder over all views' tokens.

    Args:
        channels: feature channels C (context width).
        num_views: the view count N it is built for.
        decoder: decoder sizes.
        position: position-embedding settings.
        mean: mean parameters.
    """

    def __init__(self, channels: int, num_views: int, decoder: DecoderConfig,
                 position: PositionConfig, mean: MeanParams) -> None:
        super().__init__()
        self.num_views = num_views
        self.position = (MultiViewPositionEmbedding(channels, position)
                         if position.enabled else None)
        self.decoder = TransformerDecoder(decoder, channels, num_queries=1 + num_views)
        self.dec_pose = nn.Linear(decoder.dim, POSE_6D)
        self.dec_shape = nn.Linear(decoder.dim, 10)
        self.dec_orient = nn.Linear(decoder.dim, 6)
        self.dec_cam = nn.Linear(decoder.dim, 3)
        self.register_buffer("init_body_pose", mean.body_pose_6d.reshape(1, POSE_6D).clone())
        self.register_buffer("init_betas", mean.betas.reshape(1, 10).clone())
        self.register_buffer("init_global_orient", mean.global_orient_6d.reshape(1, 6).clone())
        self.register_buffer("init_cam", mean.cam.reshape(1, 3).clone())

    def forward(self, features: torch.Tensor, view_mask: torch.Tensor) -> HeadOutput:
        """features (B, V, C, h, w), view_mask (B, V) with exactly N True per sample."""
        check_view_count(view_mask, self.num_views, "camera_tokens")
        context, context_mask = view_tokens(features, view_mask, self.position)
        tokens = self.decoder(context, context_mask)  # (B, 1+N, D)
        body = tokens[:, 0]  # (B, D)
        cams = tokens[:, 1:].reshape(-1, tokens.shape[-1])  # (B*N, D): query k = k-th real view
        return body_output(self.dec_pose(body) + self.init_body_pose,
                           self.dec_shape(body) + self.init_betas,
                           self.dec_orient(cams) + self.init_global_orient,
                           self.dec_cam(cams) + self.init_cam, view_mask)


class AttentionMLPHead(nn.Module):
    """(c) CPE cameras + attention-weighted fusion of pooled features + an IEF body MLP.

    Args:
        channels: feature channels C.
        config: MLP sizes and IEF iterations.
        camera: CPE sizes.
        mean: mean parameters.
    """

    def __init__(self, channels: int, config: MLPHeadConfig, camera: CameraHeadConfig,
                 mean: MeanParams) -> None:
        super().__init__()
        self.camera = CameraHead(channels, camera, mean)
        self.attention = nn.Linear(channels, channels)
        self.trunk = _IterativeMLP(channels + POSE_6D + 10, config)
        self.dec_pose = nn.Linear(config.hidden_dim, POSE_6D)
        self.dec_shape = nn.Linear(config.hidden_dim, 10)
        _small_init(self.dec_pose, self.dec_shape)
        self.init_body_pose: torch.Tensor
        self.init_betas: torch.Tensor
        self.register_buffer("init_body_pose", mean.body_pose_6d.reshape(1, POSE_6D).clone())
        self.register_buffer("init_betas", mean.betas.reshape(1, 10).clone())

    def fuse(self, pooled: torch.Tensor, view_mask: torch.Tensor) -> torch.Tensor:
        """(B, V, C) pooled features -> (B, C): sum_v softmax_v(Linear(f_v)) * f_v, real v only."""
        logits = self.attention(pooled).masked_fill(~view_mask[..., None], float("-inf"))
        weights = logits.softmax(dim=1)  # (B, V, C), zero at padded views
        result: torch.Tensor = (weights * pooled).sum(dim=1)
        return result

    def forward(self, features: torch.Tensor, view_mask: torch.Tensor) -> HeadOutput:
        """features (B, V, C, h, w), view_mask (B, V) bool."""
        pooled_real = pooled_real_views(features, view_mask)  # (N_real, C)
        orient_6d, cam = self.camera(pooled_real)
        fused = self.fuse(scatter_views(pooled_real, view_mask), view_mask)
        b = features.shape[0]
        pose = self.init_body_pose.expand(b, -1)
        betas = self.init_betas.expand(b, -1)
        for _ in range(self.trunk.iterations):
            hidden = self.trunk(torch.cat([fused, pose, betas], dim=-1))
            pose = pose + self.dec_pose(hidden)
            betas = betas + self.dec_shape(hidden)
        return body_output(pose, betas, orient_6d, cam, view_mask)
