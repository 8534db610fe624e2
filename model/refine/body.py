"""The cheap body path of the refinement: K target points of a posed body, no mesh.

Target points are fixed linear combinations of the skinned vertices, ``x_k = sum_i r_ki v'_i``
(a (K, M) regressor: the H36M-17 regressor for ground-truth joints, another map for a 2D
detector's keypoints). With linear blend skinning ``v'_i = sum_j w_ij A_j v_i`` the sums over
vertices can be taken once, ahead of time (exact, not an approximation):

    x_k = sum_j R_j P_kj(beta, theta) + W_kj a_j,   A_j = [R_j | a_j]
    P_kj = sum_i r_ki w_ij (T_i + S_i beta + D_i f(theta)),   W_kj = sum_i r_ki w_ij

so a pose costs the 24-joint kinematic chain plus a (K, 24) contraction instead of skinning
thousands of vertices. The chain is composed level by level of the tree (9 levels for SMPL's
24 joints) rather than joint by joint, which keeps autograd graphs short.
"""

import torch
from torch import nn

from model.body.lbs import pose_features
from model.body.smpl import SMPL


def _tree_levels(parents: list[int]) -> list[list[int]]:
    """Joints grouped by depth in the tree: level 0 is the root."""
    depth = [0] * len(parents)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    return [[j for j in range(len(parents)) if depth[j] == d] for d in range(max(depth) + 1)]


def _cpu64(x: torch.Tensor) -> torch.Tensor:
    return x.detach().to("cpu", torch.float64)


def _take(x: torch.Tensor, index: list[int]) -> torch.Tensor:
    """``x[:, index]``, as a view when `index` is a run or one repeated entry (cheaper)."""
    first = index[0]
    if index == list(range(first, first + len(index))):
        return x[:, first:first + len(index)]
    if all(i == first for i in index):
        return x[:, first:first + 1]  # broadcasts against the level
    return x[:, index]


class KeypointBody(nn.Module):
    """K regressed points (and the root joint) of an SMPL-layout body, without the mesh.

    Args:
        body: the body model (its buffers are contracted with `regressor` once, here), on
            any device.
        regressor: (K, M) vertex weights of the target points.

    The buffers are float64 on the CPU, where the refinement runs, whatever the device of
    `body` (a Predictor's body lives on the network's device).
    """

    joints_template: torch.Tensor
    joints_shapedirs: torch.Tensor
    points_template: torch.Tensor
    points_shapedirs: torch.Tensor
    points_posedirs: torch.Tensor | None
    points_weights: torch.Tensor
    descendants: torch.Tensor
    points_weights_below: torch.Tensor
    offset_shapedirs: torch.Tensor

    def __init__(self, body: SMPL, regressor: torch.Tensor) -> None:
        super().__init__()
        m = body.num_vertices
        if regressor.dim() != 2 or regressor.shape[1] != m:
            raise ValueError(f"regressor: expected (K, {m}), got {tuple(regressor.shape)}")
        reg = _cpu64(regressor)
        j_reg, v_template, shapedirs = (_cpu64(body.J_regressor), _cpu64(body.v_template),
                                        _cpu64(body.shapedirs))
        # J(beta) = J_reg (T + S beta): linear in beta
        self.register_buffer("joints_template", j_reg @ v_template)  # (24, 3)
        self.register_buffer("joints_shapedirs", torch.einsum("jm,mcs->jcs", j_reg, shapedirs))
        support = (reg != 0).any(dim=0).nonzero(as_tuple=True)[0]  # (U,) vertices read
        reg = reg[:, support]
        rw = reg[:, :, None] * _cpu64(body.lbs_weights)[support][None]  # (K, U, 24) r_ki w_ij
        self.register_buffer("points_template",
                             torch.einsum("kmj,mc->kjc", rw, v_template[support]))
        self.register_buffer("points_shapedirs", torch.einsum(
            "kmj,mcs->kjcs", rw, shapedirs[support]))
        posedirs = None
        if body.posedirs is not None:
            posedirs = torch.einsum("kmj,mcp->kjcp", rw, _cpu64(body.posedirs)[support])
        self.register_buffer("points_posedirs", posedirs)
        self.register_buffer("points_weights", rw.sum(dim=1))  # (K, 24)
        parents = [int(p) for p in body.parents.tolist()]
        desc = torch.eye(len(parents), dtype=torch.float64)  # desc[j, i] = i is j or below j
        for i in range(len(parents) - 1, 0, -1):  # children after parents: sweep upwards
            desc[parents[i]] += desc[i]
        self.register_buffer("descendants", desc.clamp_max(1.0))
        # W^D_kj = sum over i below j of W_ki: the weight of point k that joint j moves
        self.register_buffer("points_weights_below", self.points_weights @ desc.T)
        # d J_j / d beta - d J_parent(j) / d beta; the root's own
        js = self.joints_shapedirs
        self.register_buffer("offset_shapedirs", js - js[[max(p, 0) for p in parents]]
                             * (torch.arange(len(parents)) > 0)[:, None, None])
        self.parents = parents
        self.levels = _tree_levels(self.parents)
        order = [j for level in self.levels for j in level]
        self._unorder = None if order == sorted(order) else sorted(
            range(len(order)), key=order.__getitem__)
        # position of each joint's parent inside the previous level's list
        self._parent_slot = [[self.levels[d - 1].index(self.parents[j]) for j in level]
                             for d, level in enumerate(self.levels) if d > 0]
        self.num_points = int(regressor.shape[0])

    def rest_joints(self, betas: torch.Tensor) -> torch.Tensor:
        """(B, 10) -> (B, 24, 3) rest-pose joints ``J(beta)``, metres."""
        return self.joints_template + torch.einsum("jcs,bs->bjc", self.joints_shapedirs, betas)

    def chain(self, rest: torch.Tensor, rotmats: torch.Tensor
              ) -> tuple[torch.Tensor, torch.Tensor]:
        """Compose the kinematic chain: ``G_j = G_parent(j) R_j``, ``p_j = p_parent + G_parent
        (J_j - J_parent)``.

        Args:
            rest: (B, 24, 3) rest joints.
            rotmats: (B, 24, 3, 3) local rotations, the root first.

        Returns:
            world rotations G (B, 24, 3, 3) and posed joint locations p (B, 24, 3).
        """
        offset = rest - rest[:, [max(p, 0) for p in self.parents]]  # J_j - J_parent(j)
        rots, locs = [rotmats[:, :1]], [rest[:, :1]]  # level 0: the root, (B, 1, ...)
        for d in range(1, len(self.levels)):
            joints, slot = self.levels[d], self._parent_slot[d - 1]
            parent_rot = _take(rots[-1], slot)  # (B, L or 1, 3, 3)
            locs.append(_take(locs[-1], slot)
                        + (parent_rot @ _take(offset, joints)[..., None])[..., 0])
            rots.append(parent_rot @ _take(rotmats, joints))
        world_rot = torch.cat(rots, dim=1)  # (B, 24, 3, 3) in level order
        world_loc = torch.cat(locs, dim=1)  # (B, 24, 3)
        if self._unorder is not None:
            world_rot, world_loc = world_rot[:, self._unorder], world_loc[:, self._unorder]
        return world_rot, world_loc

    def contributions(self, betas: torch.Tensor, rotmats: torch.Tensor, rest: torch.Tensor,
                      world_rot: torch.Tensor, world_loc: torch.Tensor) -> torch.Tensor:
        """``y_kj = G_j P_kj + W_kj a_j``, what joint j's transform adds to point k.

        ``a_j = p_j - G_j J_j`` is the skinning transform's translation; the points are
        ``x_k = sum_j y_kj``. Returns (B, K, 24, 3), metres.
        """
        trans = world_loc - (world_rot @ rest[..., None])[..., 0]  # (B, 24, 3) a_j
        # P_kj = P_T + P_S beta (+ P_D f(theta))
        p = self.points_template + torch.einsum("kjcs,bs->bkjc", self.points_shapedirs, betas)
        if self.points_posedirs is not None:
            p = p + torch.einsum("kjcp,bp->bkjc", self.points_posedirs, pose_features(rotmats))
        y = torch.einsum("bjrc,bkjc->bkjr", world_rot, p)
        return y + self.points_weights[None, :, :, None] * trans[:, None]

    def forward(self, betas: torch.Tensor, rotmats: torch.Tensor) -> tuple[torch.Tensor,
                                                                            torch.Tensor]:
        """Pose the target points.

        Args:
            betas: (B, 10) shape coefficients.
            rotmats: (B, 24, 3, 3) local rotations, the root first.

        Returns:
            points (B, K, 3) and the root joint J0 (B, 3), model coordinates, metres.
        """
        rest = self.rest_joints(betas)  # (B, 24, 3)
        world_rot, world_loc = self.chain(rest, rotmats)
        y = self.contributions(betas, rotmats, rest, world_rot, world_loc)
        return y.sum(dim=2), rest[:, 0]
