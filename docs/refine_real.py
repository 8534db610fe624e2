"""The network's estimate beside the keypoint-refined one on real photos: docs/refine_real.png.

    python docs/refine_real.py --skimage-wheel <scikit-image wheel>
    python docs/refine_real.py --opencv-doc DIR --out <outside docs/>.png   # + 2 full-body

The photos are `docs/keypoints_real.py`'s: the committed picture holds those of named licence,
all three cut by the frame (scikit-image's astronaut, at the waist, and camera, at the thighs;
matplotlib's grace_hopper, at the chest); `--opencv-doc` adds two full-body photos of opencv-doc
(messi5, basketball1), whose licences are not stated: for local looks only, never into docs/.
Each row: the photo with BlazePose's keypoints (hollow: outside the image, not fitted), the
square crop the network read (grey beyond the image), the demo network's mesh drawn through
its camera, and the mesh after `?refine=keypoints` (one view each: the same `Predictor` path as
the service, `UHMR_DETECTOR=blazepose`); the captions give the view's `truncated` and
`people_detected`.
"""

from __future__ import annotations

import argparse
import io
import logging
import sys
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "docs"))

from keypoints_real import licensed_photos, local_photos  # noqa: E402

from model.data.crop import PAD_VALUE, CropTransform, crop_image, points_to_crop  # noqa: E402
from model.inference import ModelSpec, Predictor  # noqa: E402
from model.inference.cli import draw_overlay  # noqa: E402

log = logging.getLogger(__name__)
HEIGHT = 360  # panel height, pixels


def _panel(image: np.ndarray, text: str) -> np.ndarray:
    scale = HEIGHT / image.shape[0]
    panel = cv2.resize(image, (round(image.shape[1] * scale), HEIGHT),
                       interpolation=cv2.INTER_AREA)
    bar = np.full((40, panel.shape[1], 3), 255, np.uint8)
    for k, line in enumerate(text.split("\n")[:2]):
        cv2.putText(bar, line[: panel.shape[1] // 7], (4, 16 + 18 * k),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([panel, bar], axis=0)


def _keypoints(image: np.ndarray, points: np.ndarray | None, presence: np.ndarray | None,
               transform: CropTransform | None = None) -> np.ndarray:
    """Keypoints on the photo (or, with `transform`, on its crop): filled inside the image,
    hollow outside it (presence 0: not fitted)."""
    out = np.ascontiguousarray(image.copy())
    if points is None or presence is None:
        return out
    if transform is not None:
        points = points_to_crop(points, transform)
    radius = max(2, round(out.shape[0] / 90))
    for p, inside in zip(points, presence > 0, strict=True):
        cv2.circle(out, (int(p[0]), int(p[1])), radius, (0, 220, 0), -1 if inside else 1,
                   cv2.LINE_AA)
    return out


def row(predictor: Predictor, caption: str, image: np.ndarray) -> np.ndarray:
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    data = buf.getvalue()
    network = predictor.run([predictor.prepare_files([data])])[0]
    refined = predictor.run([predictor.prepare_files([data], refine=True)])[0]
    view = refined.views[0]
    seen = view.detected_keypoints
    report = refined.refinement
    errors = ""
    if report is not None and report.views:
        v = report.views[0]
        errors = (f"reprojection {v.error_before_px or float('nan'):.0f} -> "
                  f"{v.error_after_px or float('nan'):.0f} px ({report.reason})")
        log.info("%s: %s, %d keypoints, truncated %s, people %s", caption, errors,
                 v.num_keypoints, view.truncated, view.people_detected)
    x1, y1, x2, y2 = view.crop_box
    transform = square_box_of(x1, y1, x2, y2)
    points = None if seen is None else seen.points
    presence = None if seen is None else seen.presence
    panels = [
        _panel(_keypoints(image, points, presence),
               f"{caption.split(' (')[0]}\ntruncated {str(view.truncated).lower()}, "
               f"people {view.people_detected}"),
        _panel(_keypoints(crop_image(image, transform, PAD_VALUE), points, presence, transform),
               "the crop read, with the\npoints outside the image"),
        _panel(draw_overlay(image, network, network.views[0]), "network (demo, synthetic-only)"),
        _panel(draw_overlay(image, refined, refined.views[0]),
               f"refined to the keypoints\n{errors}"),
    ]
    return np.concatenate(panels, axis=1)


def square_box_of(x1: float, y1: float, x2: float, y2: float) -> CropTransform:
    """The crop box (square, full-image pixels) read back at 256 pixels."""
    return CropTransform(((x1 + x2) / 2.0, (y1 + y2) / 2.0), x2 - x1, 256)


def main() -> None:
    logging.basicConfig(level=logging.INFO)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skimage-wheel", type=Path, default=None)
    parser.add_argument("--opencv-doc", type=Path, help="opencv-doc's examples/data folder")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "refine_real.png")
    args = parser.parse_args()
    photos = licensed_photos(args.skimage_wheel)
    if args.opencv_doc is not None:
        if args.out.resolve().parent == (ROOT / "docs").resolve():
            parser.error("photos of unstated licence: write --out outside docs/")
        photos += local_photos(args.opencv_doc)
    if not photos:
        parser.error("no photo found")
    predictor = Predictor.from_spec(ModelSpec(detector="blazepose"))
    rows = [row(predictor, caption, image) for caption, image in photos]
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255)
            for r in rows]
    Image.fromarray(np.concatenate(rows, axis=0)).save(args.out, optimize=True)
    log.info("%s: %d photos", args.out, len(rows))


if __name__ == "__main__":
    main()
