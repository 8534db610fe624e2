"""Draw the default body at rest and in a few poses (`docs/body_default.png`).

    python -m model.body.figure [--out docs/body_default.png]

A small software painter's-algorithm renderer on matplotlib (a `dev` dependency), so the
picture needs neither GL nor a renderer package.
"""

import argparse
import logging
from pathlib import Path

import numpy as np
import torch

from model.body.joints import SMPL_JOINT_NAMES
from model.body.smpl import SMPL, load_default_body
from model.geometry.rotation import axis_angle_to_matrix

logger = logging.getLogger(__name__)
DEFAULT_OUT = Path(__file__).resolve().parents[2] / "docs" / "body_default.png"


def body_pose_from(degrees: dict[str, tuple[float, float, float]]) -> torch.Tensor:
    """(23, 3, 3) local rotations from ``{joint name: axis-angle in degrees}``; others identity."""
    aa = torch.zeros(24, 3, dtype=torch.float64)
    for name, rot in degrees.items():
        aa[SMPL_JOINT_NAMES.index(name)] = torch.tensor(rot, dtype=torch.float64).deg2rad()
    return axis_angle_to_matrix(aa[1:]).float()


# Axis-angle in SMPL's frame (x = body's left, y up, z forward): +x bends a knee, -x flexes a
# hip forward, -z lowers the left arm, -y bends the left elbow forward.
POSES: dict[str, dict[str, tuple[float, float, float]]] = {
    "rest (zero pose)": {},
    "walking": {
        "left_hip": (-30, 0, 0), "right_hip": (20, 0, 0), "left_knee": (45, 0, 0),
        "right_knee": (10, 0, 0), "left_shoulder": (0, 0, -65), "right_shoulder": (0, 0, 65),
        "left_elbow": (0, -30, 0), "right_elbow": (0, 20, 0),
    },
    "sitting": {
        "left_hip": (-90, 0, 0), "right_hip": (-90, 0, 0), "left_knee": (90, 0, 0),
        "right_knee": (90, 0, 0), "left_shoulder": (0, 0, -75), "right_shoulder": (0, 0, 75),
        "left_elbow": (0, -90, 0), "right_elbow": (0, 90, 0),
    },
    "reaching": {
        "spine1": (10, 0, 0), "spine2": (10, 0, 0), "neck": (0, 30, 0),
        "left_shoulder": (0, 0, 60), "right_shoulder": (0, 60, 0), "right_elbow": (0, 90, 0),
        "left_hip": (0, 0, 20), "left_knee": (30, 0, 0),
    },
}  # fmt: skip


def shade(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangles (F, 3, 2) seen from +z, their grey levels (F,) and depths (F,)."""
    tri = vertices[faces]  # (F, 3, 3)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True) + 1e-12
    light = np.array([0.4, 0.6, 1.0]) / np.linalg.norm([0.4, 0.6, 1.0])
    grey = 0.25 + 0.75 * np.clip(normals @ light, 0.0, 1.0)
    return tri[:, :, :2], grey, tri[:, :, 2].mean(axis=1)


VIEWS: tuple[tuple[str, float], ...] = (("front", 0.0), ("three-quarter", -50.0))


def draw(model: SMPL, out: Path, poses: dict[str, dict[str, tuple[float, float, float]]]) -> None:
    """Render `model` (mean shape) in each pose, one column per pose, one row per view."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    body_pose = torch.stack([body_pose_from(p) for p in poses.values()])
    n = len(poses)
    with torch.no_grad():
        output = model(torch.zeros(n, model.num_betas), body_pose, torch.eye(3).expand(n, 3, 3))
    faces = model.faces.numpy()
    fig, axes = plt.subplots(len(VIEWS), n, figsize=(3.0 * n, 3.6 * len(VIEWS)), dpi=110,
                             squeeze=False)  # fmt: skip
    for row, (view, yaw_deg) in enumerate(VIEWS):
        yaw = np.radians(yaw_deg)
        turn = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
        for ax, title, verts in zip(axes[row], poses, output.vertices.numpy(), strict=True):
            tri, grey, depth = shade(verts @ turn.T, faces)
            edge1, edge2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
            front = edge1[:, 0] * edge2[:, 1] - edge1[:, 1] * edge2[:, 0] > 0
            order = np.argsort(depth[front])
            colours = np.stack([grey * 0.92, grey * 0.78, grey * 0.68], axis=1)[front][order]
            ax.add_collection(PolyCollection(list(tri[front][order]), facecolors=colours,
                                             edgecolors=colours, linewidths=0.2))  # fmt: skip
            ax.set_xlim(-0.95, 0.95)
            ax.set_ylim(verts[:, 1].min() - 0.05, verts[:, 1].min() + 1.95)
            ax.set_aspect("equal")
            ax.set_title(f"{title}, {view}", fontsize=9)
            ax.axis("off")
    fig.suptitle("Default body (betas = 0); front: the body's left is on the right", fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    """Command line: draw the default body figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--model", type=Path, default=None, help="an .npz/.pkl body instead")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    model = load_default_body() if args.model is None else SMPL.from_file(args.model)
    draw(model, args.out, POSES)
    logger.info("wrote %s", args.out)


if __name__ == "__main__":
    main()
