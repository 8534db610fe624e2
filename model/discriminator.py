"""The HMR adversarial pose and shape prior (Kanazawa et al. 2018; 4D-Humans' layout).

Three kinds of critic share one module, 25 scores per sample:
- 23 per-joint critics on each body joint's rotation matrix (a shared 1x1-conv embedding of the
  9 entries, then one linear score per joint),
- one shape critic on the betas,
- one full-pose critic on all 23 joint embeddings together.

Parameter names follow the official ``discriminator.*`` keys (reference §8), so an official
discriminator state dict loads as is. Training is least-squares GAN (LSGAN):

    generator:      sum_k (D_k(fake) - 1)^2 / B             (`model.losses`)
    discriminator:  sum_k D_k(fake)^2 / B + sum_k (D_k(real) - 1)^2 / B
"""

import torch
import torch.nn.functional as F
from torch import nn

NUM_BODY_JOINTS = 23
NUM_BETAS = 10
NUM_SCORES = NUM_BODY_JOINTS + 2  # per joint, shape, full pose


class Discriminator(nn.Module):
    """HMR's factorised critic: (B, 23, 3, 3) body pose + (B, 10) betas -> (B, 25) scores."""

    def __init__(self) -> None:
        super().__init__()
        self.D_conv1 = nn.Conv2d(9, 32, kernel_size=1)
        self.D_conv2 = nn.Conv2d(32, 32, kernel_size=1)
        self.pose_out = nn.ModuleList(nn.Linear(32, 1) for _ in range(NUM_BODY_JOINTS))
        self.betas_fc1 = nn.Linear(NUM_BETAS, 10)
        self.betas_fc2 = nn.Linear(10, 5)
        self.betas_out = nn.Linear(5, 1)
        self.D_alljoints_fc1 = nn.Linear(32 * NUM_BODY_JOINTS, 1024)
        self.D_alljoints_fc2 = nn.Linear(1024, 1024)
        self.D_alljoints_out = nn.Linear(1024, 1)

    def forward(self, body_pose: torch.Tensor, betas: torch.Tensor) -> torch.Tensor:
        """Score body poses and shapes; 1 = looks real, 0 = looks generated.

        Args:
            body_pose: (B, 23, 3, 3) rotation matrices.
            betas: (B, 10).

        Returns:
            (B, 25): 23 per-joint scores, the shape score, the full-pose score.
        """
        b = body_pose.shape[0]
        x = body_pose.reshape(b, NUM_BODY_JOINTS, 1, 9).permute(0, 3, 1, 2)  # (B, 9, 23, 1)
        x = F.relu(self.D_conv1(x))
        x = F.relu(self.D_conv2(x))  # (B, 32, 23, 1)
        per_joint = torch.cat(
            [head(x[:, :, j, 0]) for j, head in enumerate(self.pose_out)], dim=1
        )  # (B, 23)
        s = F.relu(self.betas_fc1(betas))
        s = F.relu(self.betas_fc2(s))
        shape = self.betas_out(s)  # (B, 1)
        a = x.reshape(b, -1)  # (B, 32*23)
        a = F.relu(self.D_alljoints_fc1(a))
        a = F.relu(self.D_alljoints_fc2(a))
        full = self.D_alljoints_out(a)  # (B, 1)
        return torch.cat([per_joint, shape, full], dim=1)


def discriminator_loss(
    critic: Discriminator,
    fake_body_pose: torch.Tensor,
    fake_betas: torch.Tensor,
    real_body_pose: torch.Tensor,
    real_betas: torch.Tensor,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The LSGAN critic loss (unweighted); the predictions are detached here.

    Args:
        critic: the discriminator.
        fake_body_pose: (B, 23, 3, 3) predicted; fake_betas: (B, 10).
        real_body_pose: (R, 23, 3, 3) from the pose prior; real_betas: (R, 10).

    Returns:
        The loss and its log ``{"disc_fake", "disc_real"}``.
    """
    b = fake_body_pose.shape[0]
    # one forward over fakes and reals (DistributedDataParallel allows one per backward)
    scores = critic(torch.cat([fake_body_pose.detach(), real_body_pose]),
                    torch.cat([fake_betas.detach(), real_betas]))  # (B + R, 25)
    fake, real = scores[:b], scores[b:]
    loss_fake = fake.square().sum() / fake.shape[0]
    loss_real = (real - 1.0).square().sum() / real.shape[0]
    return loss_fake + loss_real, {"disc_fake": float(loss_fake.detach()),
                                     "disc_real": float(loss_real.detach())}
