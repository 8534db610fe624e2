"""What BlazePose's points and world landmarks get wrong on a rig: issue 29's diagnostics.

Reads the keypoint caches of `bench/refine_detector.py` (``data/keypoint_cache/NAME.pkl``, the
points of `uhmr eval --refine detector`) and the sets' truth, and prints per set:

- world landmarks: the rotation that best maps each view's landmarks of the 12 named limb
  points onto the true joints (camera frame; Kabsch), its median angle and its median signed
  component about the camera's x axis (the pitch), and the torso's tilt towards the camera
  (hips -> shoulders out of the image plane) by the landmarks and by the truth;
- 2D points: the median distance to the true joints (confident points), the torso (hips ->
  shoulders) and legs (hips -> ankles) lengths over the truth's in the image;
- the truth: how far the torso leans from the image's vertical (what an upright prior would
  pull it to).

``--oracle-regions NAME=DIR``: instead, read every view again with the landmark model alone on a
region made from the true joints (centre the pelvis, upright along pelvis -> thorax, side 2.5 x
the largest joint distance from the pelvis, i.e. 1.2 x BlazePose's own rule on that radius),
then BlazePose's own second pass, and write the cache ``NAME_oracle.pkl``: an upper bound of a
second pass on a region from the first fit. Then `bench/refine_detector.py --data
NAME_oracle=DIR` fits those points.

    python bench/keypoint_bias.py --data overhead=data/synth/overhead
"""

import argparse
import pickle
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import cpu_name  # noqa: E402
from model.keypoints.joint_map import BLAZEPOSE_NAMES, load_joint_map  # noqa: E402
from model.training.builders import open_dataset  # noqa: E402

PELVIS, THORAX, NECK, HEAD = 0, 8, 9, 10  # H36M-17 rows


def kabsch(target: np.ndarray, source: np.ndarray) -> np.ndarray:
    """The rotation R (3, 3) with R source_i ~ target_i (both centred, (N, 3))."""
    u, _, vt = np.linalg.svd(source.T @ target)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    out: np.ndarray = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return out


def rotvec_deg(r: np.ndarray) -> np.ndarray:
    angle = np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    n = np.linalg.norm(axis)
    return np.degrees(axis / n * angle) if n > 1e-9 else np.zeros(3)


def diagnose(name: str, path: str, cache: dict[Any, Any]) -> dict[str, float]:
    jm = load_joint_map()
    named = (jm.h36m_joints >= 0).nonzero().flatten()
    points = [jm.indices[int(k)] for k in named]
    joints = jm.h36m_joints[named].numpy()
    names = [BLAZEPOSE_NAMES[p] for p in points]

    def rows(part: str) -> list[int]:
        return [n for n, nm in enumerate(names) if nm.endswith(part)]

    sh, hp, an = rows("shoulder"), rows("hip"), rows("ankle")
    data = open_dataset(path)
    angle: list[float] = []
    pitch: list[float] = []
    tilt_lm: list[float] = []
    tilt_true: list[float] = []
    err: list[float] = []
    torso: list[float] = []
    legs: list[float] = []
    lean: list[float] = []
    for (i, v), kp in sorted(cache.items()):
        s = data.load_views(i, [v])  # type: ignore[attr-defined]
        true3 = s.gt_joints3d[0].numpy().astype(np.float64)
        d = true3[THORAX] - true3[PELVIS]
        lean.append(abs(float(np.degrees(np.arctan2(d[0], -d[1])))))
        if kp is None:
            continue
        g, w = true3[joints], np.asarray(kp.world, np.float64)[points]
        rv = rotvec_deg(kabsch(g - g.mean(0), w - w.mean(0)))
        angle.append(float(np.linalg.norm(rv)))
        pitch.append(float(rv[0]))
        for pts, out in ((w, tilt_lm), (g, tilt_true)):
            up = pts[sh].mean(0) - pts[hp].mean(0)
            out.append(float(np.degrees(np.arcsin(-up[2] / np.linalg.norm(up)))))
        m = s.crop_matrix[0].numpy().astype(np.float64)
        side = float(s.images.shape[-1])
        found = ((kp.points[points] @ m[:, :2].T + m[:, 2]) + 0.5) / side * 256.0 - 0.5
        true = (s.gt_joints2d[0].numpy().astype(np.float64)[joints] + 0.5) * 256.0 - 0.5
        ok = kp.visibility[points] * kp.presence[points] > 0.3
        if ok.sum() >= 8:
            err.append(float(np.median(np.linalg.norm(found[ok] - true[ok], axis=1))))

        def length(p: np.ndarray, a: list[int], b: list[int]) -> float:
            return float(np.linalg.norm(p[a].mean(0) - p[b].mean(0)))

        torso.append(length(found, sh, hp) / max(length(true, sh, hp), 1e-3))
        legs.append(length(found, hp, an) / max(length(true, hp, an), 1e-3))
    med = {k: float(np.median(v)) for k, v in (
        ("landmarks_rotation_error_deg", angle), ("landmarks_pitch_error_deg_signed", pitch),
        ("landmarks_torso_tilt_deg", tilt_lm), ("true_torso_tilt_deg", tilt_true),
        ("keypoint_error_px_confident", err), ("torso_length_ratio", torso),
        ("legs_length_ratio", legs), ("true_torso_lean_from_vertical_deg", lean))}
    med["true_torso_lean_over_10deg_pct"] = 100.0 * float(np.mean(np.array(lean) > 10.0))
    med["views"] = float(len(angle))
    print(name, " ".join(f"{k}={v:.2f}" for k, v in med.items()), flush=True)
    return med


def oracle_regions(name: str, path: str, cache_dir: Path) -> None:
    import cv2

    from model.data.crop import denormalise_image
    from model.evaluation.refinement import DETECTOR_MIN_SIDE, crop_keypoints
    from model.inference.locate import within_image
    from model.keypoints import BlazePose
    from model.keypoints.landmarks import roi_from_alignment

    pose_model = BlazePose()
    data = open_dataset(path)
    out: dict[tuple[int, int], Any] = {}
    for i in range(len(data)):
        views = list(range(int(data.num_views(i))))
        s = data.load_views(i, views)  # type: ignore[attr-defined]
        for v, crop in zip(views, denormalise_image(s.images), strict=True):
            side = crop.shape[0]
            read = max(side, DETECTOR_MIN_SIDE)
            image = cv2.resize(np.ascontiguousarray(crop), (read, read),
                               interpolation=cv2.INTER_CUBIC)
            true = (s.gt_joints2d[v].numpy().astype(np.float64) + 0.5) * read - 0.5
            pelvis = true[PELVIS]
            up = true[[THORAX, NECK, HEAD]].mean(0) - pelvis
            radius = float(np.linalg.norm(true - pelvis, axis=1).max())
            lm = pose_model.landmarks(image, roi_from_alignment(
                pelvis, pelvis + up / np.linalg.norm(up) * 1.2 * radius))
            if not lm.score >= pose_model.config.min_pose_score:
                out[(i, v)] = None
                continue
            again = pose_model._refine(image, lm)
            lm = again[1] if again is not None else lm
            pose = SimpleNamespace(keypoints=lm.keypoints, visibility=lm.visibility,
                                   presence=lm.presence, score=lm.score, detector_score=None,
                                   world_landmarks=lm.world)
            out[(i, v)] = within_image(crop_keypoints(pose, s.crop_matrix[v], read / side),
                                       (int(s.image_size[v][0]), int(s.image_size[v][1])))
    (cache_dir / f"{name}_oracle.pkl").write_bytes(pickle.dumps(out))
    print(f"{name}_oracle: {len(out)} views, {sum(o is None for o in out.values())} without a "
          "person", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", action="append", default=[], metavar="NAME=DIR")
    parser.add_argument("--oracle-regions", action="append", default=[], metavar="NAME=DIR")
    parser.add_argument("--cache", type=Path, default=ROOT / "data" / "keypoint_cache")
    args = parser.parse_args()
    print(cpu_name())
    for spec in args.oracle_regions:
        name, _, path = spec.partition("=")
        oracle_regions(name, path, args.cache)
    for spec in args.data:
        name, _, path = spec.partition("=")
        diagnose(name, path, pickle.loads((args.cache / f"{name}.pkl").read_bytes()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
