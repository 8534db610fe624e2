"""Draw docs/synthetic_sample.png: one `uhmr synth` sample, every view, its joints projected.

The sample is written and read back through the real pipeline (`write_dataset`, then
`ShardReader`), with full images kept. Each column is one camera: on top the full image with
the tight person box (green), the jittered square crop box (yellow) and the stored 2D H36M-17
joints in full-image pixels; below, the stored crop with the stored normalised crop joints
(crop px / crop size - 0.5) mapped back to its pixels. Left limbs are drawn warm, right cool.

    .venv/bin/python docs/synthetic_sample.py --out docs/synthetic_sample.png
"""

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.config import RigConfig, SynthConfig  # noqa: E402
from model.data.shards import ShardReader  # noqa: E402
from model.data.synthetic import write_dataset  # noqa: E402

# H36M-17 bones and which side each belongs to (1 = left, -1 = right, 0 = centre)
BONES = ((0, 1, -1), (1, 2, -1), (2, 3, -1), (0, 4, 1), (4, 5, 1), (5, 6, 1), (0, 7, 0),
         (7, 8, 0), (8, 9, 0), (9, 10, 0), (8, 11, 1), (11, 12, 1), (12, 13, 1), (8, 14, -1),
         (14, 15, -1), (15, 16, -1))
COLORS = {1: (255, 90, 40), -1: (40, 140, 255), 0: (240, 240, 240)}  # RGB
TILE = 220  # side of each drawn tile, pixels


def _skeleton(image: np.ndarray, joints: np.ndarray, visible: np.ndarray, scale: float) -> None:
    thick = max(1, round(2 * scale))
    for a, b, side in BONES:
        if visible[a] and visible[b]:
            pa, pb = (tuple(int(round(c)) for c in joints[i]) for i in (a, b))
            cv2.line(image, pa, pb, COLORS[side], thick, cv2.LINE_AA)
    for j, p in enumerate(joints):
        if visible[j]:
            cv2.circle(image, (int(round(p[0])), int(round(p[1]))), thick + 1, (255, 255, 255),
                       -1, cv2.LINE_AA)


def _label(image: np.ndarray, text: str) -> None:
    cv2.putText(image, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(image, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                cv2.LINE_AA)


def draw(directory: Path, index: int = 0) -> np.ndarray:
    """The picture (H, W, 3) uint8 RGB of sample `index` of a dataset with full images."""
    stored = ShardReader(directory).load(index, full_images=True)
    a = stored.arrays
    columns = []
    for v, (full, crop) in enumerate(zip(stored.full_images, stored.crops, strict=True)):
        h, w = full.shape[:2]
        scale = TILE / max(h, w)
        top = cv2.resize(full, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
        top = cv2.copyMakeBorder(top, 0, TILE - top.shape[0], 0, TILE - top.shape[1],
                                 cv2.BORDER_CONSTANT, value=(30, 30, 30))
        x1, y1, x2, y2 = (a["person_box"][v] * scale).round().astype(int)
        cv2.rectangle(top, (x1, y1), (x2, y2), (60, 220, 60), 1, cv2.LINE_AA)
        half = a["crop_side"][v] / 2 * scale
        cx, cy = a["crop_center"][v] * scale
        cv2.rectangle(top, (int(cx - half), int(cy - half)), (int(cx + half), int(cy + half)),
                      (250, 220, 40), 1, cv2.LINE_AA)
        vis = a["joints_vis"][v] > 0
        _skeleton(top, a["joints2d_full"][v] * scale, np.ones(17, bool), 0.6)
        rot, trans = a["cam_rotation"][v], a["cam_translation"][v]
        pelvis = rot.T @ (a["joints3d"][v][0] - trans)  # world (SMPL frame, y up)
        rel = -rot.T @ trans - pelvis  # pelvis -> camera centre
        elevation = np.degrees(np.arcsin(rel[1] / np.linalg.norm(rel)))
        azimuth = np.degrees(np.arctan2(rel[0], rel[2]))
        _label(top, f"{v}: az {azimuth:+.0f} el {elevation:+.0f} f {a['k'][v][0, 0]:.0f}")
        bottom = cv2.resize(crop, (TILE, TILE), interpolation=cv2.INTER_LINEAR)
        crop_px = (a["joints2d"][v] + 0.5) * TILE  # normalised crop coords -> drawn pixels
        _skeleton(bottom, crop_px, vis, 1.0)
        _label(bottom, f"{crop.shape[0]} px crop, {int(vis.sum())}/17 inside")
        columns.append(np.concatenate([top, bottom], axis=0))
    per_row = 4
    while len(columns) % per_row:
        columns.append(np.full_like(columns[0], 255))
    rows = [np.concatenate(columns[i:i + per_row], axis=1) for i in range(0, len(columns), per_row)]
    return np.concatenate(rows, axis=0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/synthetic_sample.png"))
    parser.add_argument("--seed", type=int, default=4)
    parser.add_argument("--views", type=int, default=8)
    args = parser.parse_args()
    config = dataclasses.replace(
        SynthConfig(), num_samples=1, seed=args.seed, full_images=True,
        rig=dataclasses.replace(RigConfig(), num_views=(args.views, args.views),
                                image_size=(640, 480), focal_px=(400.0, 900.0)))
    with tempfile.TemporaryDirectory() as tmp:
        write_dataset(Path(tmp) / "sample", config, progress=False)
        picture = draw(Path(tmp) / "sample")
    cv2.imwrite(str(args.out), cv2.cvtColor(picture, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_PNG_COMPRESSION, 9])


if __name__ == "__main__":
    main()
