import pytest
import torch

from model.config import CameraHeadConfig
from model.networks.errors import NetworkConfigError
from model.networks.heads import CameraHead
from model.networks.mean_params import load_mean_params


def _head(activation: str) -> CameraHead:
    torch.manual_seed(0)
    return CameraHead(16, CameraHeadConfig(hidden_dim=32, activation=activation),
                      load_mean_params()).eval()


def _affine_defect(head: CameraHead) -> float:
    """|f(a + b) - f(a) - f(b) + f(0)| over both outputs: 0 for an affine map."""
    a, b = torch.randn(2, 5, 16)
    with torch.no_grad():
        outs = [head(x) for x in (a + b, a, b, torch.zeros_like(a))]
    return max(float((o[0] - o[1] - o[2] + o[3]).abs().max()) for o in zip(*outs, strict=True))


def test_official_camera_head_is_affine_and_gelu_is_not() -> None:
    assert _affine_defect(_head("none")) < 1e-5
    assert _affine_defect(_head("gelu")) > 1e-3


def test_unknown_camera_activation_is_a_config_error() -> None:
    with pytest.raises(NetworkConfigError, match="camera activation 'relu6'"):
        _head("relu6")
