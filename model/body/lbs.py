"""Linear blend skinning for SMPL-layout bodies: pure, batched, differentiable functions.

Notation (SMPL paper, Loper et al. 2015): T template, B_S shape blend shapes, B_P pose blend
shapes, J joint regressor, W skinning weights, G global joint transforms. All functions work in
the dtype of their inputs (float32 or float64) and keep autograd intact. Shapes: B batch,
M vertices, J joints (24 for SMPL), S shape components, P = 9 * (J - 1) pose features.
"""

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class SkinnedBody:
    """What `lbs` returns."""

    vertices: torch.Tensor  # (B, M, 3) posed vertices, metres
    joints: torch.Tensor  # (B, J, 3) posed joint locations, metres
    v_shaped: torch.Tensor  # (B, M, 3) shaped vertices in the rest pose


def blend_shapes(betas: torch.Tensor, shapedirs: torch.Tensor) -> torch.Tensor:
    """Shape blend offsets ``B_S(beta) = sum_s beta_s S_s``.

    Args:
        betas: (B, S) shape coefficients.
        shapedirs: (M, 3, S) shape blend shapes, metres per unit beta.

    Returns:
        (B, M, 3) vertex offsets in metres.
    """
    return torch.einsum("bs,mks->bmk", betas, shapedirs)


def vertices_to_joints(regressor: torch.Tensor, vertices: torch.Tensor) -> torch.Tensor:
    """Regress joints as fixed linear combinations of vertices: ``J = R v``.

    Args:
        regressor: (J, M) vertex weights (rows sum to 1 for location-covariant joints).
        vertices: (B, M, 3).

    Returns:
        (B, J, 3).
    """
    return torch.einsum("jm,bmk->bjk", regressor, vertices)


def pose_features(rotmats: torch.Tensor) -> torch.Tensor:
    """SMPL's pose feature ``vec(R_j - I)`` over the non-root joints.

    Args:
        rotmats: (B, J, 3, 3) local joint rotations, the root first.

    Returns:
        (B, 9 * (J - 1)), zero at the rest pose.
    """
    eye = torch.eye(3, dtype=rotmats.dtype, device=rotmats.device)
    return (rotmats[:, 1:] - eye).flatten(1)  # (B, 9*(J-1))


def pose_blend_shapes(rotmats: torch.Tensor, posedirs: torch.Tensor) -> torch.Tensor:
    """Pose corrective offsets ``B_P(theta) = sum_n (R_n(theta) - R_n(theta*)) P_n``.

    Args:
        rotmats: (B, J, 3, 3) local joint rotations, the root first.
        posedirs: (M, 3, P) pose blend shapes with P = 9 * (J - 1).

    Returns:
        (B, M, 3) vertex offsets in metres.
    """
    return torch.einsum("bp,mkp->bmk", pose_features(rotmats), posedirs)


def rigid_transforms(
    rotmats: torch.Tensor, joints: torch.Tensor, parents: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Compose the local joint transforms along the kinematic tree.

    Each joint's local transform rotates about the joint and carries the rest offset to its
    parent: ``T_j = [R_j | J_j - J_parent(j)]`` (``T_0 = [R_0 | J_0]``), and
    ``G_j = G_parent(j) T_j``. The skinning transform removes the rest location:
    ``A_j = G_j [I | -J_j]``, so ``A_j`` maps a rest-pose point to its posed location.

    Args:
        rotmats: (B, J, 3, 3) local rotations, the root first.
        joints: (B, J, 3) rest-pose joint locations.
        parents: (J,) int64 parent indices, root -1, parents before children.

    Returns:
        posed_joints (B, J, 3) and skinning transforms A (B, J, 4, 4).
    """
    num_joints = joints.shape[1]
    parent_list = [int(p) for p in parents.tolist()]
    rel_joints = joints.clone()
    rel_joints[:, 1:] = joints[:, 1:] - joints[:, parent_list[1:]]  # (B, J, 3)

    # world rotation and location of each joint, built root first
    world_rot: list[torch.Tensor] = [rotmats[:, 0]]
    world_loc: list[torch.Tensor] = [rel_joints[:, 0]]
    for j in range(1, num_joints):
        p = parent_list[j]
        world_rot.append(world_rot[p] @ rotmats[:, j])
        world_loc.append(world_loc[p] + (world_rot[p] @ rel_joints[:, j, :, None])[..., 0])
    rot = torch.stack(world_rot, dim=1)  # (B, J, 3, 3)
    posed_joints = torch.stack(world_loc, dim=1)  # (B, J, 3)

    # A_j = [G_rot | G_loc - G_rot J_j]
    trans = posed_joints - (rot @ joints[..., None])[..., 0]  # (B, J, 3)
    top = torch.cat([rot, trans[..., None]], dim=-1)  # (B, J, 3, 4)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1.0
    return posed_joints, torch.cat([top, bottom], dim=-2)


def skin(vertices: torch.Tensor, transforms: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Linear blend skinning ``v'_i = sum_j w_ij A_j v_i``.

    Args:
        vertices: (B, M, 3) rest-pose vertices (shape and pose correctives applied).
        transforms: (B, J, 4, 4) skinning transforms from `rigid_transforms`.
        weights: (M, J) skinning weights, rows sum to 1.

    Returns:
        (B, M, 3) posed vertices.
    """
    blended = torch.einsum("mj,bjrc->bmrc", weights, transforms[..., :3, :])  # (B, M, 3, 4)
    return (blended[..., :3] @ vertices[..., None])[..., 0] + blended[..., 3]


def lbs(
    betas: torch.Tensor,
    rotmats: torch.Tensor,
    v_template: torch.Tensor,
    shapedirs: torch.Tensor,
    posedirs: torch.Tensor | None,
    J_regressor: torch.Tensor,
    parents: torch.Tensor,
    lbs_weights: torch.Tensor,
) -> SkinnedBody:
    """Shape, pose and skin an SMPL-layout body.

    Args:
        betas: (B, S) shape coefficients.
        rotmats: (B, J, 3, 3) local joint rotations, the root (global orientation) first.
        v_template: (M, 3) rest-pose template, metres.
        shapedirs: (M, 3, S) shape blend shapes.
        posedirs: (M, 3, 9 * (J - 1)) pose blend shapes, or None for no pose correctives.
        J_regressor: (J, M) joint regressor.
        parents: (J,) int64 kinematic tree, root -1.
        lbs_weights: (M, J) skinning weights.

    Returns:
        `SkinnedBody` with posed vertices (B, M, 3), posed joints (B, J, 3) and the shaped
        rest-pose vertices (B, M, 3).
    """
    # v_shaped = T + B_S(beta);  J(beta) = J_regressor v_shaped
    v_shaped = v_template + blend_shapes(betas, shapedirs)
    rest_joints = vertices_to_joints(J_regressor, v_shaped)
    # v_posed = v_shaped + B_P(theta)
    v_posed = v_shaped
    if posedirs is not None:
        v_posed = v_shaped + pose_blend_shapes(rotmats, posedirs)
    posed_joints, transforms = rigid_transforms(rotmats, rest_joints, parents)
    vertices = skin(v_posed, transforms, lbs_weights)
    return SkinnedBody(vertices=vertices, joints=posed_joints, v_shaped=v_shaped)
