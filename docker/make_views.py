"""Render the views docker/verify.sh sends to the container: one body, three cameras.

    .venv/bin/python docker/make_views.py                       # docker/fixtures/view_*.png
    .venv/bin/python docker/make_views.py --body b.npz --out D  # another body, another folder

The project's own renderer (`model.data.render`, moderngl on EGL) draws the embedded default
body (or `--body`) in an A-pose, seen from the front and from 50 degrees to either side, over a
wall-and-floor background. Deterministic for a given body file.
"""

import argparse
import logging
import math
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from model.body.smpl import load_body_model
from model.data.render import Lighting, Renderer
from model.data.rig import look_at

logger = logging.getLogger("make_views")

IMAGE_SIZE_PX = (384, 480)  # (W, H)
FOCAL_PX = 560.0
DISTANCE_M = 3.2
AZIMUTHS_DEG = (0.0, 50.0, -50.0)
SHOULDER_DROP_DEG = 60.0
LEFT_SHOULDER, RIGHT_SHOULDER = 16, 17  # SMPL joint indices


def _rz(deg: float) -> torch.Tensor:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def posed_body(body_file: Path | None) -> tuple[np.ndarray, np.ndarray]:
    """The body in an A-pose, model frame (y up, facing +z): vertices (M, 3), faces (F, 3)."""
    body = load_body_model(body_file)
    body_pose = torch.eye(3).repeat(1, 23, 1, 1)  # (1, 23, 3, 3)
    # the left arm points along +x, the right along -x: turn each down about z
    body_pose[0, LEFT_SHOULDER - 1] = _rz(-SHOULDER_DROP_DEG)
    body_pose[0, RIGHT_SHOULDER - 1] = _rz(SHOULDER_DROP_DEG)
    out = body(torch.zeros(1, body.num_betas), body_pose, torch.eye(3)[None])
    return out.vertices[0].double().numpy(), body.faces.numpy()


def background(width: int, height: int) -> np.ndarray:
    """A pale wall over a darker floor, (H, W, 3) uint8."""
    yy = np.linspace(0.0, 1.0, height)[:, None, None]
    wall = np.array([196.0, 204.0, 214.0]) * (1.0 - 0.15 * yy)
    floor = np.array([128.0, 112.0, 96.0]) * (1.0 - 0.3 * (yy - 0.72))
    img = np.where(yy < 0.72, wall, floor)
    return np.broadcast_to(img, (height, width, 3)).clip(0, 255).astype(np.uint8).copy()


def render_views(body_file: Path | None, out_dir: Path) -> list[Path]:
    """Write view_0.png ... for the cameras in AZIMUTHS_DEG; return the paths."""
    vertices, faces = posed_body(body_file)
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    width, height = IMAGE_SIZE_PX
    k = np.array([[FOCAL_PX, 0.0, (width - 1) / 2], [0.0, FOCAL_PX, (height - 1) / 2],
                  [0.0, 0.0, 1.0]])
    colors = np.array([0.78, 0.52, 0.42])
    renderer = Renderer()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, azimuth in enumerate(AZIMUTHS_DEG):
        a = math.radians(azimuth)
        position = centre + DISTANCE_M * np.array([math.sin(a), 0.08, math.cos(a)])
        rotation = look_at(position, centre)
        translation = -rotation @ position  # X_cam = R X + t
        result = renderer.render(
            vertices, faces, colors, k, (width, height), rotation, translation,
            lighting=Lighting(), background=background(width, height), cull_back_faces=True,
        )
        path = out_dir / f"view_{i}.png"
        Image.fromarray(result.image).save(path, optimize=True)
        logger.info("%s: person covers %d pixels", path, int(result.mask.sum()))
        paths.append(path)
    renderer.release()
    return paths


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--body", type=Path, default=None,
                        help="SMPL-layout body file; default: the embedded default body")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "fixtures")
    args = parser.parse_args()
    render_views(args.body, args.out)


if __name__ == "__main__":
    main()
