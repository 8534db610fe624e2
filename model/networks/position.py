"""The multi-view sine position embedding of AVF (reference §2.3) and its learned adapter.

The official ``SinePositionalEncoding3D`` (from PETR's code base, but index-based: no camera
parameters) embeds three 1-based indices per token: the view k of N, the row y of h and the
column x of w. Each index becomes ``p = k / (K + 1e-6) * 2 pi`` with K that axis's length, so
**the view embedding depends on the sample's view count N**: the last view always gets about
2 pi, view k of N gets k/N * 2 pi. Per axis there are F = C/2 channels laid out as a block of F/2
sines followed by a block of F/2 cosines (not interleaved):

    j < F/2:  sin(p / T^(2j/F))        j >= F/2:  cos(p / T^(2(j - F/2)/F))

and the axes are concatenated as [view | row | column] (3F = 3C/2 channels). The learned
adapter ``Conv1x1(3C/2 -> mC) -> ReLU -> Conv1x1(mC -> C)`` maps the table to the feature
width; the result is added to the features before they become decoder tokens.

With a view mask, a sample's real views are numbered by their order among its real views
(padding does not count), and N is its own number of real views.
"""

import math

import torch
from torch import nn

from model.config import PositionConfig
from model.networks.errors import NetworkConfigError

_EPS = 1e-6  # the official normalisation guard
_SCALE = 2.0 * math.pi
_CACHE_SIZE = 64  # eval-mode embeddings kept (one per view count and map size)


def _axis_embedding(index: torch.Tensor, length: int, num_feats: int,
                    temperature: float) -> torch.Tensor:
    """1-based float32 `index` (...) on an axis of `length` -> (..., num_feats) [sin | cos]."""
    p = index / (index.new_full((), float(length)) + _EPS) * _SCALE  # float32 as the official
    dim_t = torch.arange(num_feats, dtype=torch.float32, device=index.device)
    dim_t = temperature ** (2 * torch.div(dim_t, 2, rounding_mode="floor") / num_feats)
    angles = p[..., None] / dim_t  # (..., F)
    return torch.cat([angles[..., 0::2].sin(), angles[..., 1::2].cos()], dim=-1)


def sine_table(
    n_views: int,
    height: int,
    width: int,
    channels: int,
    temperature: float = 10000.0,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """The raw sine table of one sample with `n_views` views (the adapter's input).

    Args:
        n_views: the sample's view count N (>= 1).
        height, width: the feature-map size (h, w).
        channels: feature channels C (even); each axis gets C/2 channels.
        temperature: frequency base T.
        device: where to build it.

    Returns:
        (N, 3C/2, h, w) float32: channels [view block | row block | column block].
    """
    if channels % 2:
        raise NetworkConfigError(f"the position embedding needs an even channel count, got "
                                 f"{channels}")
    num_feats = channels // 2
    ones = torch.ones(n_views, height, width, dtype=torch.float32, device=device)
    k = ones.cumsum(0)  # 1-based view index, (N, h, w)
    y = ones.cumsum(1)
    x = ones.cumsum(2)
    pos = torch.cat([
        _axis_embedding(k, n_views, num_feats, temperature),
        _axis_embedding(y, height, num_feats, temperature),
        _axis_embedding(x, width, num_feats, temperature),
    ], dim=-1)  # (N, h, w, 3F)
    return pos.permute(0, 3, 1, 2).contiguous()


class MultiViewPositionEmbedding(nn.Module):
    """Per-view position embedding (B, V, C, h, w) for a padded batch.

    Args:
        channels: feature channels C of the backbone.
        config: adapter width and sine temperature.
    """

    def __init__(self, channels: int, config: PositionConfig) -> None:
        super().__init__()
        if channels % 2:
            raise NetworkConfigError(
                f"the position embedding needs an even channel count, got {channels}")
        self.channels = channels
        self.temperature = config.temperature
        hidden = config.hidden_mult * channels
        self._cache: dict[tuple[object, ...], torch.Tensor] = {}
        self._cache_owner: tuple[torch.Tensor, ...] = ()
        self.adapter = nn.Sequential(
            nn.Conv2d(channels * 3 // 2, hidden, kernel_size=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, channels, kernel_size=1),
        )

    def _weight(self) -> torch.Tensor:
        conv = self.adapter[0]
        assert isinstance(conv, nn.Conv2d)
        return conv.weight

    def for_view_count(self, n_views: int, height: int, width: int) -> torch.Tensor:
        """(N, C, h, w): the embedding of views 1..N of a sample with N views.

        It depends on the weights and (N, h, w) only, so without gradients in eval mode it is
        computed once and reused until a weight changes (an optimiser step or a load bumps the
        tensors' version counters or replaces them).
        """
        key = None
        if not self.training and not torch.is_grad_enabled():
            params = tuple(self.adapter.parameters())
            if len(params) != len(self._cache_owner) or any(
                    a is not b for a, b in zip(params, self._cache_owner, strict=True)):
                self._cache.clear()  # parameters were replaced (e.g. load with assign=True)
                self._cache_owner = params
            key = (n_views, height, width,
                   tuple((p.device, p.dtype, p.data_ptr(), p._version) for p in params))
            cached = self._cache.get(key)
            if cached is not None:
                return cached
        weight = self._weight()
        table = sine_table(n_views, height, width, self.channels, self.temperature, weight.device)
        # In the weights' dtype even under autocast (float16 / bfloat16 serving): the cached
        # result must not depend on the precision of the call that filled the cache, and
        # `forward` writes it into a buffer of the weights' dtype.
        with torch.autocast(weight.device.type, enabled=False):
            result: torch.Tensor = self.adapter(table.to(weight.dtype))
        if key is not None:
            if len(self._cache) >= _CACHE_SIZE:
                self._cache.clear()
            self._cache[key] = result
        return result

    def forward(self, view_mask: torch.Tensor, height: int, width: int) -> torch.Tensor:
        """Embeddings for every real view of a padded batch.

        Args:
            view_mask: (B, V) bool, True at real views; each sample numbers its real views
                1..N in order and uses its own N.
            height, width: the feature-map size (h, w).

        Returns:
            (B, V, C, h, w); zeros at padded views.
        """
        b, v = view_mask.shape
        counts = view_mask.sum(dim=1)  # (B,)
        ranks = view_mask.long().cumsum(dim=1) - 1  # (B, V): 0-based rank among real views
        out = self._weight().new_zeros(b, v, self.channels, height, width)
        for n in torch.unique(counts).tolist():
            if n == 0:
                continue
            select = view_mask & (counts == n)[:, None]  # (B, V)
            out[select] = self.for_view_count(int(n), height, width)[ranks[select]]
        return out
