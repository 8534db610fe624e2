"""A known body seen by known cameras, and a perturbed estimate of it, for the refiner tests."""

from dataclasses import dataclass

import numpy as np
import torch

from model.body.joints import H36M_FLIP, H36M_JOINT_NAMES
from model.body.smpl import SMPL
from model.data.anatomy import params_to_rotations
from model.data.rig import look_at
from model.refine import KeypointRefiner
from model.refine.residuals import Problem, State
from model.refine.so3 import rotvec_to_matrix

F64 = torch.float64
IMAGE_PX = 1000.0
FOCAL_PX = 1000.0
# a walking-like pose in the anatomical angles of model.data.anatomy (degrees)
POSE_PARAMS = {
    "l_leg_theta": 25.0, "l_leg_phi": 90.0, "r_leg_theta": 15.0, "r_leg_phi": -90.0,
    "l_knee": 35.0, "r_knee": 15.0, "l_arm_theta": 35.0, "l_arm_phi": -60.0, "l_elbow": 40.0,
    "r_arm_theta": 50.0, "r_arm_phi": 70.0, "r_elbow": 70.0, "spine_flex": 10.0,
    "spine_twist": 10.0, "neck_twist": 20.0,
}  # fmt: skip


@dataclass(frozen=True)
class Scene:
    """One request: the truth, the refiner's inputs built from it, and a perturbed start."""

    betas: torch.Tensor  # (1, 10)
    body_pose: torch.Tensor  # (1, 23, 3, 3)
    global_orient: torch.Tensor  # (1, V, 3, 3)
    translation: torch.Tensor  # (1, V, 3)
    focal: torch.Tensor  # (1, V)
    principal_point: torch.Tensor  # (1, V, 2)
    keypoints_2d: torch.Tensor  # (1, V, 17, 2) exact projections
    start_betas: torch.Tensor
    start_body_pose: torch.Tensor
    start_global_orient: torch.Tensor
    start_translation: torch.Tensor

    @property
    def num_views(self) -> int:
        return int(self.focal.shape[1])

    def inputs(self, start: bool = True, **changes: torch.Tensor) -> dict[str, torch.Tensor]:
        """Keyword arguments of `KeypointRefiner.refine` (all views real, full confidence)."""
        v = self.num_views
        out = {
            "betas": self.start_betas if start else self.betas,
            "body_pose": self.start_body_pose if start else self.body_pose,
            "global_orient": self.start_global_orient if start else self.global_orient,
            "translation": self.start_translation if start else self.translation,
            "focal": self.focal, "principal_point": self.principal_point,
            "view_mask": torch.ones(1, v, dtype=torch.bool),
            "keypoints_2d": self.keypoints_2d,
            "confidence": torch.ones(1, v, 17, dtype=F64),
        }  # fmt: skip
        out.update(changes)
        return out


def make_scene(refiner: KeypointRefiner, body: SMPL, num_views: int, seed: int = 0,
               perturb: float = 1.0, betas_std: float = 0.7) -> Scene:
    """A ring of `num_views` cameras 4 m away, 10 deg above, looking at a walking body."""
    rng = np.random.default_rng(seed)
    pose_np, _ = params_to_rotations(POSE_PARAMS)
    body_pose = torch.from_numpy(pose_np)[None]
    betas = torch.from_numpy(rng.normal(0.0, betas_std, size=(1, 10)))
    j0 = refiner.points.rest_joints(betas)[0, 0].numpy()  # SMPL root joint
    orients, transls = [], []
    for v in range(num_views):
        azimuth = 2.0 * np.pi * v / num_views + 0.3
        elevation = np.radians(10.0)
        position = 4.0 * np.array([np.sin(azimuth) * np.cos(elevation), np.sin(elevation),
                                   np.cos(azimuth) * np.cos(elevation)])
        r_wc = look_at(position, np.zeros(3))
        # world = body frame (global_orient I): X_cam = R (X - p) = R (X - J0) + J0 + t
        orients.append(r_wc)
        transls.append(r_wc @ (j0 - position) - j0)
    global_orient = torch.from_numpy(np.stack(orients))[None]
    translation = torch.from_numpy(np.stack(transls))[None]
    focal = torch.full((1, num_views), FOCAL_PX, dtype=F64)
    principal = torch.full((1, num_views, 2), IMAGE_PX / 2.0, dtype=F64)
    keypoints = refiner.project(betas, body_pose, global_orient, translation, focal, principal)

    def noise(*shape: int, scale: float) -> torch.Tensor:
        return torch.from_numpy(rng.normal(0.0, scale * perturb, size=shape))

    return Scene(
        betas=betas, body_pose=body_pose, global_orient=global_orient, translation=translation,
        focal=focal, principal_point=principal, keypoints_2d=keypoints,
        start_betas=betas + noise(1, 10, scale=0.3),
        start_body_pose=body_pose @ rotvec_to_matrix(noise(1, 23, 3, scale=0.1)),
        start_global_orient=rotvec_to_matrix(noise(1, num_views, 3, scale=0.1)) @ global_orient,
        start_translation=translation * (1.0 + noise(1, num_views, 1, scale=0.05))
        + noise(1, num_views, 3, scale=0.03),
    )  # fmt: skip


def body_joints_mm(body: SMPL, betas: torch.Tensor, body_pose: torch.Tensor) -> torch.Tensor:
    """(B, 17, 3) pelvis-centred H36M joints in the body frame, millimetres."""
    eye = torch.eye(3).expand(betas.shape[0], 3, 3)
    joints = body(betas.float(), body_pose.float(), eye).h36m_joints.double()
    return 1000.0 * (joints - joints[:, :1])


ARMS = ("shoulder", "elbow", "wrist")
LEGS = ("hip", "knee", "ankle")


def h36m_sides() -> tuple[torch.Tensor, torch.Tensor]:
    """(flip, groups) of the H36M-17 joints: arms 0, legs 1, the middle none."""
    groups = []
    for name in H36M_JOINT_NAMES:
        part = name.removeprefix("left_").removeprefix("right_")
        groups.append(0 if part in ARMS else 1 if part in LEGS else -1)
    return torch.tensor(H36M_FLIP), torch.tensor(groups)


def other_person(refiner: KeypointRefiner, scene: Scene, view: int) -> torch.Tensor:
    """The keypoints with `view`'s replaced by another pose (SMPL's rest pose) seen there."""
    rest = torch.eye(3, dtype=F64).expand(1, 23, 3, 3)
    other = refiner.project(scene.betas, rest, scene.global_orient, scene.translation,
                            scene.focal, scene.principal_point)
    kp = scene.keypoints_2d.clone()
    kp[0, view] = other[0, view]
    return kp


def random_problem(b: int, v: int, k: int, fit: torch.Tensor, seed: int
                   ) -> tuple[Problem, State]:
    """A batch of `b` requests of `v` views and `k` points with random poses, cameras and
    targets (`fit`: the fitted views), and a random state: for the Jacobian tests."""
    g = torch.Generator().manual_seed(seed)

    def rand(*shape: int, scale: float = 1.0) -> torch.Tensor:
        return scale * torch.randn(*shape, generator=g, dtype=F64)

    t0 = torch.cat([rand(b, v, 2, scale=0.2), 8.0 + rand(b, v, 1).abs()], dim=-1)
    problem = Problem(
        pose0=rotvec_to_matrix(rand(b, 23, 3, scale=0.3)), rot0=rotvec_to_matrix(rand(b, v, 3)),
        t0=t0, focal=1000.0 + 100.0 * rand(b, v).abs(), center=500.0 + rand(b, v, 2),
        size=300.0 + rand(b, v).abs(), target=500.0 + 100.0 * rand(b, v, k, 2), fit=fit,
    )  # fmt: skip
    state = State(rand(b, 23, 3, scale=0.2), rand(b, 10), rand(b, v, 3, scale=0.2),
                  rand(b, v, 3, scale=0.1))
    return problem, state
