"""Skinning quality around a bent joint: edge stretch and local volume (collapse) ratios.

    python -m model.body.quality        # the 90-degree bend table of the default body

Region: the vertices within `radius` of the joint in the rest pose. Edge ratios compare posed
to rest edge lengths inside it (tearing shows as long stretches, collapse as short edges).
The local volume is the sum of the signed tetrahedra from the joint to each region face,
posed over rest: LBS collapse ("candy wrapper", a crushed knee) shows as a ratio well below 1.
"""

import argparse
import logging
from dataclasses import dataclass

import numpy as np
import torch

from model.body.joints import NUM_BODY_JOINTS, SMPL_JOINT_NAMES
from model.body.smpl import SMPL, load_default_body
from model.geometry.rotation import axis_angle_to_matrix

logger = logging.getLogger(__name__)

# (joint, axis-angle in degrees): 90-degree bends in SMPL's frame. Knees bend back (+x), hips
# flex forward (-x), elbows bend forward (-y left / +y right), shoulders lower the arm to
# the side (-z left / +z right) or raise it forward.
BENDS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("left_knee", (90, 0, 0)),
    ("right_knee", (90, 0, 0)),
    ("left_hip", (-90, 0, 0)),
    ("right_hip", (-90, 0, 0)),
    ("left_elbow", (0, -90, 0)),
    ("right_elbow", (0, 90, 0)),
    ("left_shoulder", (0, 0, -90)),
    ("right_shoulder", (0, 0, 90)),
    ("left_shoulder", (0, 90, 0)),
    ("right_shoulder", (0, -90, 0)),
)


@dataclass(frozen=True)
class BendMetrics:
    """Deformation statistics of one bend, over the region around the joint."""

    joint: str
    edge_ratio_min: float  # shortest posed/rest edge length ratio
    edge_ratio_max: float  # longest posed/rest edge length ratio
    volume_ratio: float  # posed/rest local volume
    flipped_faces: int  # region faces whose normal turned by more than 150 degrees


def _local_volume(verts: np.ndarray, faces: np.ndarray, centre: np.ndarray) -> float:
    a, b, c = (verts[faces[:, k]] - centre for k in range(3))
    return float(np.einsum("fi,fi->f", a, np.cross(b, c)).sum() / 6.0)


def _normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    n = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    return np.asarray(n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-15))


def bend_metrics(
    model: SMPL, joint: str, axis_angle_deg: tuple[float, float, float], radius: float = 0.12
) -> BendMetrics:
    """Pose the mean shape with one joint rotated and measure the deformation around it."""
    j = SMPL_JOINT_NAMES.index(joint)
    aa = torch.zeros(NUM_BODY_JOINTS + 1, 3, dtype=torch.float64)
    aa[j] = torch.tensor(axis_angle_deg, dtype=torch.float64).deg2rad()
    rot = axis_angle_to_matrix(aa).to(model.v_template.dtype)
    betas = torch.zeros(2, model.num_betas, dtype=model.v_template.dtype)
    body_pose = torch.stack([torch.eye(3, dtype=rot.dtype).expand(NUM_BODY_JOINTS, 3, 3),
                             rot[1:]])  # fmt: skip
    with torch.no_grad():
        out = model(betas, body_pose, torch.eye(3, dtype=rot.dtype).expand(2, 3, 3))
    rest, posed = out.vertices[0].double().numpy(), out.vertices[1].double().numpy()
    c_rest, c_posed = out.joints[0, j].double().numpy(), out.joints[1, j].double().numpy()
    faces = model.faces.numpy()
    inside = np.linalg.norm(rest - c_rest, axis=1) < radius
    region = faces[inside[faces].all(axis=1)]
    edges = np.unique(np.sort(region[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
    ratio = np.linalg.norm(posed[edges[:, 0]] - posed[edges[:, 1]], axis=1) / np.linalg.norm(
        rest[edges[:, 0]] - rest[edges[:, 1]], axis=1
    )
    vol = _local_volume(posed, region, c_posed) / _local_volume(rest, region, c_rest)
    # a face's normal may turn with its limb (up to the bend angle), never by ~180 degrees
    cos = np.einsum("fi,fi->f", _normals(rest, region), _normals(posed, region))
    return BendMetrics(
        joint=joint,
        edge_ratio_min=float(ratio.min()),
        edge_ratio_max=float(ratio.max()),
        volume_ratio=vol,
        flipped_faces=int(np.sum(cos < np.cos(np.radians(150)))),
    )


def main(argv: list[str] | None = None) -> None:
    """Command line: the bend table of the default body (or of ``--model``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="an .npz/.pkl body instead of the default")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    model = load_default_body() if args.model is None else SMPL.from_file(args.model)
    logger.info("| bend (deg) | edge ratio min | edge ratio max | volume ratio | flipped |")
    logger.info("|---|---|---|---|---|")
    for joint, aa in BENDS:
        m = bend_metrics(model.double(), joint, aa)
        logger.info("| %s %s | %.3f | %.3f | %.3f | %d |", joint, aa, m.edge_ratio_min,
                    m.edge_ratio_max, m.volume_ratio, m.flipped_faces)  # fmt: skip


if __name__ == "__main__":
    main()
