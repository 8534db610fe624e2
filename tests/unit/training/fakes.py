"""Small stand-ins for the body model and the network output, for loss and trainer tests."""

from dataclasses import dataclass

import torch

from model.data.collate import MultiViewBatch
from model.geometry.rotation import axis_angle_to_matrix


@dataclass
class FakeBodyOutput:
    h36m_joints: torch.Tensor  # (N, 17, 3)


class FakeBody(torch.nn.Module):
    """A differentiable toy body: joints depend on betas, body_pose and the root rotation."""

    def __init__(self) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(1)
        self.register_buffer("template", torch.randn(17, 3, generator=g) * 0.3)

    def forward(self, betas: torch.Tensor, body_pose: torch.Tensor, global_orient: torch.Tensor,
                transl: torch.Tensor | None = None) -> FakeBodyOutput:
        local = self.template + 0.1 * body_pose[:, :17, :, 0] + 0.05 * betas[:, :3, None].mT
        joints = local @ global_orient.transpose(-1, -2)
        if transl is not None:
            joints = joints + transl[:, None]
        return FakeBodyOutput(h36m_joints=joints)


@dataclass
class FakeOutput:
    body_pose: torch.Tensor
    betas: torch.Tensor
    global_orient: torch.Tensor
    cam_t: torch.Tensor


def random_rotations(*shape: int) -> torch.Tensor:
    return axis_angle_to_matrix(torch.randn(*shape, 3))


def random_output(b: int, v: int) -> FakeOutput:
    cam_t = torch.cat([torch.randn(b, v, 2) * 0.1, 40.0 + torch.rand(b, v, 1) * 10], dim=-1)
    return FakeOutput(
        body_pose=random_rotations(b, 23),
        betas=torch.randn(b, 10),
        global_orient=random_rotations(b, v),
        cam_t=cam_t,
    )


def empty_batch(view_counts: list[int], image_size: int = 8) -> MultiViewBatch:
    """A batch with random ground truth, full flags, and zeroed padded views."""
    b, v = len(view_counts), max(view_counts)
    mask = torch.arange(v)[None, :] < torch.tensor(view_counts)[:, None]
    m = mask.float()
    return MultiViewBatch(
        images=torch.randn(b, v, 3, image_size, image_size) * m[..., None, None, None],
        view_mask=mask,
        boxes=torch.zeros(b, v, 4),
        crop_matrix=torch.zeros(b, v, 2, 3),
        image_size=torch.zeros(b, v, 2),
        gt_betas=torch.randn(b, 10),
        gt_body_pose=random_rotations(b, 23),
        gt_global_orient=random_rotations(b, v),
        gt_joints3d=torch.randn(b, v, 17, 3),
        gt_joints2d=torch.randn(b, v, 17, 2) * 0.2,
        joints_vis=m[..., None].expand(b, v, 17).clone(),
        has_smpl=torch.ones(b, dtype=torch.bool),
        has_joints3d=torch.ones(b, dtype=torch.bool),
    )
