import math

import torch

from model.config import PositionConfig
from model.networks.position import MultiViewPositionEmbedding, sine_table


def _reference(n: int, h: int, w: int, channels: int) -> torch.Tensor:
    """The table from its formula in float64 (block layout, 1-based, normalised by length)."""
    feats = channels // 2
    j = torch.arange(feats, dtype=torch.float64)
    freq = 10000.0 ** (2 * (j % (feats // 2)) / feats)  # (F,)

    def axis(size: int) -> torch.Tensor:
        p = torch.arange(1, size + 1, dtype=torch.float64) / (size + 1e-6) * 2 * math.pi
        a = p[:, None] / freq  # (size, F)
        return torch.where(j < feats // 2, a.sin(), a.cos())

    table = torch.cat([
        axis(n)[:, None, None, :].expand(n, h, w, feats),
        axis(h)[None, :, None, :].expand(n, h, w, feats),
        axis(w)[None, None, :, :].expand(n, h, w, feats),
    ], dim=-1)
    return table.permute(0, 3, 1, 2)


def test_sine_table_is_the_formula() -> None:
    for n, h, w, c in [(1, 2, 2, 8), (5, 3, 2, 16), (16, 4, 3, 32)]:
        torch.testing.assert_close(sine_table(n, h, w, c).double(), _reference(n, h, w, c),
                                   atol=2e-6, rtol=0)


def test_view_embedding_depends_on_the_view_count() -> None:
    """View k of N gets k/N * 2pi: the last view is the same for every N, the first is not."""
    two, four = sine_table(2, 1, 1, 8), sine_table(4, 1, 1, 8)
    torch.testing.assert_close(two[1, :4], four[3, :4])  # last view, view block
    torch.testing.assert_close(two[0, :4], four[1, :4])  # 1/2 == 2/4
    assert not torch.allclose(two[0, :4], four[0, :4])  # 1/2 != 1/4
    torch.testing.assert_close(two[:, 4:], four[:2, 4:])  # row / column blocks ignore N


def test_each_sample_numbers_its_own_real_views() -> None:
    pe = MultiViewPositionEmbedding(8, PositionConfig(hidden_mult=2))
    mask = torch.tensor([[True, False, True, False], [True, True, True, True],
                         [False, False, False, True]])
    with torch.no_grad():
        out = pe(mask, 3, 2)
        two, four, one = (pe.for_view_count(n, 3, 2) for n in (2, 4, 1))
    torch.testing.assert_close(out[0, [0, 2]], two)
    torch.testing.assert_close(out[1], four)
    torch.testing.assert_close(out[2, 3], one[0])
    assert bool((out[~mask] == 0).all())


def test_eval_cache_is_reused_and_follows_weight_changes() -> None:
    pe = MultiViewPositionEmbedding(8, PositionConfig(hidden_mult=2)).eval()
    with torch.no_grad():
        first = pe.for_view_count(3, 2, 2)
        assert pe.for_view_count(3, 2, 2) is first  # reused
        pe.adapter[2].bias.add_(1.0)  # an in-place update (optimiser step, load) invalidates
        second = pe.for_view_count(3, 2, 2)
    torch.testing.assert_close(second, first + 1.0)
    pe.train()
    out = pe.for_view_count(3, 2, 2)
    assert out.requires_grad and out is not second  # training never reads the cache


def test_eval_cache_follows_replaced_parameters() -> None:
    pe = MultiViewPositionEmbedding(8, PositionConfig(hidden_mult=2)).eval()
    state = {k: v + 1.0 for k, v in pe.state_dict().items()}
    with torch.no_grad():
        before = pe.for_view_count(2, 2, 2)
        pe.load_state_dict(state, assign=True)
        after = pe.for_view_count(2, 2, 2)
        fresh = MultiViewPositionEmbedding(8, PositionConfig(hidden_mult=2))
        fresh.load_state_dict(state)
        torch.testing.assert_close(after, fresh.eval().for_view_count(2, 2, 2))
    assert not torch.allclose(before, after)
