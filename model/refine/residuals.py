"""Reprojection residuals of the shared body in every view, and their Jacobian in closed form.

The unknowns of one request are the rotation-vector residuals of the 23 body joints
``d_pose`` (``theta_j = theta0_j exp(d_j)``), the betas, and per view the residual of the root
orientation ``d_rot`` (``R_v = exp(d_v) R0_v``) and of the translation ``d_t``: an image shift
in units of the view's size s and a log-depth, ``z = z0 exp(d_z)``,
``t_xy = (t0_xy / z0 + d_xy s / f) z``. A body point X (model frame, ``global_orient = I``)
is seen at ``X_v = R_v (X - J0) + J0 + t_v`` and projected to ``f X_v,xy / X_v,z + c``.

Jacobians, from the chain of `model.refine.body` (G_j world rotation, p_j location of joint j):

- local rotation of joint j by ``e``: every point it moves turns about p_j by ``G_j e``, so
  ``dx_k = -[u_kj]_x G_j J_r(d_j) dd_j`` with ``u_kj = sum_{i below j} y_ki - W^D_kj p_j``;
- betas: for fixed rotations x is linear in beta through the rest joints and ``P_kj``;
- view rotation: ``dX_v = -[R_v (x - J0)]_x J_l(d_v) dd_v``.

Pose correctives (``posedirs``) enter the residuals but not the Jacobian (a Gauss-Newton
approximation; the default body has none).
"""

from dataclasses import dataclass

import torch

from model.refine.body import KeypointBody
from model.refine.so3 import exp_and_right_jacobian, rotvec_to_matrix, skew

NUM_BODY_PARAMS = 23 * 3 + 10  # d_pose then betas, per request
NUM_VIEW_PARAMS = 6  # d_rot then d_t, per view
_PROJ_XY = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=torch.float64)
_E_Z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)


@dataclass(frozen=True)
class Problem:
    """The constants of a batch: the network's estimate, cameras and targets (float64)."""

    pose0: torch.Tensor  # (B, 23, 3, 3)
    rot0: torch.Tensor  # (B, V, 3, 3), identity at padded views
    t0: torch.Tensor  # (B, V, 3), z > 0 at every view
    focal: torch.Tensor  # (B, V) pixels, 1 at padded views
    center: torch.Tensor  # (B, V, 2) pixels
    size: torch.Tensor  # (B, V) pixels that normalise the residuals
    target: torch.Tensor  # (B, V, K, 2) pixels, finite
    fit: torch.Tensor  # (B, V) float64, 1 where the view's camera is free


@dataclass(frozen=True)
class State:
    """The unknowns (see the module docstring)."""

    d_pose: torch.Tensor  # (B, 23, 3)
    betas: torch.Tensor  # (B, 10)
    d_rot: torch.Tensor  # (B, V, 3)
    d_t: torch.Tensor  # (B, V, 3)

    def body_pose(self, problem: Problem) -> torch.Tensor:
        return problem.pose0 @ rotvec_to_matrix(self.d_pose)

    def global_orient(self, problem: Problem) -> torch.Tensor:
        return rotvec_to_matrix(self.d_rot) @ problem.rot0

    def translation(self, problem: Problem) -> torch.Tensor:
        t0 = problem.t0
        z = t0[..., 2:] * self.d_t[..., 2:].exp()
        shift = self.d_t[..., :2] * (problem.size / problem.focal)[..., None]
        return torch.cat([(t0[..., :2] / t0[..., 2:] + shift) * z, z], dim=-1)

    def step(self, delta: torch.Tensor) -> "State":
        """The state moved by ``delta`` (B, 79 + 6V) in the layout of `jacobians`."""
        b, v = self.d_rot.shape[:2]
        cam = delta[:, NUM_BODY_PARAMS:].reshape(b, v, NUM_VIEW_PARAMS)
        return State(
            d_pose=self.d_pose + delta[:, :69].reshape(b, 23, 3),
            betas=self.betas + delta[:, 69:NUM_BODY_PARAMS],
            d_rot=self.d_rot + cam[..., :3],
            d_t=self.d_t + cam[..., 3:],
        )


@dataclass(frozen=True)
class Rotations:
    """The rotations of a state and the SO(3) Jacobians of their residuals."""

    body_pose: torch.Tensor  # (B, 23, 3, 3) theta0 exp(d_pose)
    global_orient: torch.Tensor  # (B, V, 3, 3) exp(d_rot) R0
    pose_jacobian: torch.Tensor  # (B, 23, 3, 3) J_r(d_pose)
    orient_jacobian: torch.Tensor  # (B, V, 3, 3) J_l(d_rot) = J_r(d_rot)^T


def rotations(problem: Problem, state: State) -> Rotations:
    """`Rotations` of `state` (each exp map computed once per state)."""
    exp_pose, jr_pose = exp_and_right_jacobian(state.d_pose)
    exp_rot, jr_rot = exp_and_right_jacobian(state.d_rot)
    return Rotations(problem.pose0 @ exp_pose, exp_rot @ problem.rot0, jr_pose,
                     jr_rot.transpose(-1, -2))


@dataclass(frozen=True)
class Linearised:
    """The residuals at a state and their Jacobians, with the body's points."""

    res: torch.Tensor  # (B, V, K, 2) normalised reprojection residuals
    j_body: torch.Tensor  # (B, V, K, 2, 79) d res / d (d_pose, betas)
    j_cam: torch.Tensor  # (B, V, K, 2, 6) d res / d (d_rot, d_t) of the view's own camera
    x: torch.Tensor  # (B, K, 3) the body's points, model frame (global_orient = I), metres
    dx_pose: torch.Tensor  # (B, K, 23, 3, 3) d x / d d_pose (point, joint, xyz, component)
    dx_betas: torch.Tensor  # (B, K, 3, 10) d x / d betas

    @property
    def dx(self) -> torch.Tensor:
        """(B, K, 3, 79) d x / d (d_pose, betas), formed when asked for."""
        pose = self.dx_pose.permute(0, 1, 3, 2, 4).flatten(-2)
        return torch.cat([pose, self.dx_betas], dim=-1)


def residuals(points: KeypointBody, problem: Problem, state: State,
              rots: Rotations | None = None) -> torch.Tensor:
    """Normalised reprojection residuals ``(x_proj - x_target) / s``, (B, V, K, 2).

    `rots` is ``rotations(problem, state)`` when the caller has it already.
    """
    return residuals_and_points(points, problem, state, rots)[0]


def residuals_and_points(points: KeypointBody, problem: Problem, state: State,
                         rots: Rotations | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The residuals (as `residuals`) and the body's points (B, K, 3), model frame."""
    out = _residuals(points, problem, state, rots, jacobian=False)
    return out.res, out.x


def linearise(points: KeypointBody, problem: Problem, state: State,
              rots: Rotations | None = None
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The residuals and their Jacobians (`rots` as in `residuals`).

    Returns:
        residuals (B, V, K, 2), d/d(d_pose, betas) (B, V, K, 2, 79) and d/d(d_rot, d_t) of
        the view's own camera (B, V, K, 2, 6).
    """
    out = linearise_all(points, problem, state, rots)
    return out.res, out.j_body, out.j_cam


def linearise_all(points: KeypointBody, problem: Problem, state: State,
                  rots: Rotations | None = None) -> Linearised:
    """`linearise` with the body's points and their own Jacobian (for `model.refine.world`)."""
    return _residuals(points, problem, state, rots, jacobian=True)


def _residuals(points: KeypointBody, problem: Problem, state: State,
               rots: Rotations | None, jacobian: bool) -> Linearised:
    b = state.betas.shape[0]
    rots = rotations(problem, state) if rots is None else rots
    pose = rots.body_pose
    eye = torch.eye(3, dtype=pose.dtype).expand(b, 1, 3, 3)
    rotmats = torch.cat([eye, pose], dim=1)  # (B, 24, 3, 3)
    rest = points.rest_joints(state.betas)
    world_rot, world_loc = points.chain(rest, rotmats)
    y = points.contributions(state.betas, rotmats, rest, world_rot, world_loc)  # (B, K, 24, 3)
    x = y.sum(dim=2)  # (B, K, 3)
    root = rest[:, 0]  # (B, 3)
    rot = rots.global_orient  # (B, V, 3, 3)
    transl = state.translation(problem)  # (B, V, 3)
    rq = torch.einsum("bvrc,bkc->bvkr", rot, x - root[:, None])  # (B, V, K, 3)
    cam = rq + (root[:, None] + transl)[:, :, None]  # (B, V, K, 3)
    z = cam[..., 2:].clamp_min(1e-6)
    f = problem.focal[..., None, None]
    s = problem.size[..., None, None]
    res = (f * cam[..., :2] / z + problem.center[:, :, None] - problem.target) / s
    if not jacobian:
        return Linearised(res, res, res, x, x, x)  # no Jacobians asked for: placeholders

    # d res / d X_cam = f / (s z) [[1, 0, -X/z], [0, 1, -Y/z]]   (B, V, K, 2, 3)
    scale = (f / (s * z))[..., None]  # (B, V, K, 1, 1)
    proj = (_PROJ_XY.to(z.dtype) - (cam[..., :2] / z)[..., None] * _E_Z.to(z.dtype)) * scale
    proj_rot = proj @ rot[:, :, None]  # (B, V, K, 2, 3): d res / d x (model frame)

    # body pose: dx_k/dd_j = -[u_kj]_x G_j J_r(d_j), joints 1..23
    below = torch.einsum("ji,bkic->bkjc", points.descendants, y)  # sum over i below j
    u = below - points.points_weights_below[None, :, :, None] * world_loc[:, None]
    dx_pose = -skew(u[:, :, 1:]) @ (world_rot[:, 1:] @ rots.pose_jacobian)[:, None]
    j_pose = torch.einsum("bvkic,bkjcd->bvkijd", proj_rot, dx_pose).flatten(-2)  # (.., 69)

    # betas: rest joints, joint locations and P_kj are linear in beta for fixed rotations
    parent_rot = torch.cat([eye, world_rot[:, [max(p, 0) for p in points.parents[1:]]]], dim=1)
    step = parent_rot @ points.offset_shapedirs  # (B, 24, 3, S) G_parent (dJ_j - dJ_parent)
    dloc = torch.einsum("ij,bics->bjcs", points.descendants, step)  # d p_j / d beta
    dtrans = dloc - world_rot @ points.joints_shapedirs  # d a_j / d beta
    dx_betas = (torch.einsum("bjrc,kjcs->bkrs", world_rot, points.points_shapedirs)
                + torch.einsum("kj,bjrs->bkrs", points.points_weights, dtrans))  # (B, K, 3, S)
    droot = points.joints_shapedirs[0]  # (3, S) d J0 / d beta
    # d res/d beta = proj (R (dx - dJ0) + dJ0)
    j_betas = proj_rot @ (dx_betas - droot)[:, None] + proj @ droot  # (B, V, K, 2, S)

    # view rotation and translation
    dx_rot = -skew(rq) @ rots.orient_jacobian[:, :, None]  # (B, V, K, 3, 3)
    zz = transl[..., 2:]  # (B, V, 1)
    shift = (problem.size / problem.focal)[..., None] * zz  # d t_xy / d d_xy
    d_transl = torch.zeros(*transl.shape[:2], 3, 3, dtype=transl.dtype)  # (B, V, 3, 3)
    d_transl[..., 0, 0] = shift[..., 0]
    d_transl[..., 1, 1] = shift[..., 0]
    d_transl[..., :, 2] = transl  # d t / d d_z = t
    j_cam = proj @ torch.cat([dx_rot, d_transl[:, :, None].expand_as(dx_rot)], dim=-1)
    return Linearised(res, torch.cat([j_pose, j_betas], dim=-1), j_cam, x, dx_pose, dx_betas)
