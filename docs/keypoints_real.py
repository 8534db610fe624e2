"""Draw BlazePose's keypoints and box, and HOG's box, on real photographs: docs/keypoints_real.png.

    python docs/keypoints_real.py                                # the photos below, if found
    python docs/keypoints_real.py --skimage-wheel /tmp/scikit_image-0.26.0-*.whl
    python docs/keypoints_real.py --opencv-doc DIR --out /tmp/keypoints_local.png

Committed picture, photos whose licences are named:

- scikit-image's `astronaut` (Eileen Collins, NASA; public domain) and `camera` (CC0, Lav
  Varshney), read through `skimage.data` when scikit-image is installed, else straight from a
  scikit-image wheel (`pip download --no-deps scikit-image`);
- matplotlib's `sample_data/grace_hopper.jpg` (Grace Hopper, a US Navy photograph: a work of
  the US federal government, public domain), matplotlib being a dev dependency.

`--opencv-doc DIR` adds Debian's opencv-doc sample photos (`messi5.jpg`, `basketball1.png`;
`apt-get download opencv-doc`, `dpkg-deb -x`, then DIR = usr/share/doc/opencv-doc/examples/data).
Their licences are not stated per file: look at them locally, never commit that picture (the
script refuses to write it into docs/).
"""

from __future__ import annotations

import argparse
import io
import logging
import sys
import zipfile
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.inference.detection import HogPersonDetector  # noqa: E402
from model.keypoints import BlazePose  # noqa: E402
from model.keypoints.joint_map import BLAZEPOSE_NAMES  # noqa: E402

log = logging.getLogger(__name__)
HEIGHT = 420  # each panel's height, pixels
BAR = 44  # caption height under each panel, pixels

# limb segments drawn between BlazePose points (names from joint_map)
BONES = [("left_shoulder", "right_shoulder"), ("left_hip", "right_hip"),
         ("left_shoulder", "left_hip"), ("right_shoulder", "right_hip"),
         ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
         ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
         ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
         ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
         ("left_ankle", "left_heel"), ("left_heel", "left_foot_index"),
         ("right_ankle", "right_heel"), ("right_heel", "right_foot_index"),
         ("left_eye", "right_eye"), ("nose", "left_eye"), ("nose", "right_eye"),
         ("left_eye", "left_ear"), ("right_eye", "right_ear")]


def _rgb(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB) if image.ndim == 2 else image[..., :3]


def _decode(data: bytes) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def licensed_photos(skimage_wheel: Path | None) -> list[tuple[str, np.ndarray]]:
    """(caption, RGB image) of the photos whose licences are named; those not found are
    skipped with a warning."""
    photos = []
    try:
        import skimage.data as skdata

        photos += [("astronaut (NASA, public domain)", _rgb(skdata.astronaut())),
                   ("camera (Lav Varshney, CC0)", _rgb(skdata.camera()))]
    except ImportError:
        if skimage_wheel is None:
            log.warning("scikit-image not installed and no --skimage-wheel: skipping its photos")
        else:
            with zipfile.ZipFile(skimage_wheel) as zf:
                photos += [("astronaut (NASA, public domain)",
                            _decode(zf.read("skimage/data/astronaut.png"))),
                           ("camera (Lav Varshney, CC0)",
                            _decode(zf.read("skimage/data/camera.png")))]
    try:
        import matplotlib

        path = Path(matplotlib.get_data_path()) / "sample_data" / "grace_hopper.jpg"
        photos.append(("grace_hopper (US Navy, public domain)", _decode(path.read_bytes())))
    except (ImportError, OSError):
        log.warning("matplotlib's grace_hopper.jpg not found: skipping it")
    return photos


def local_photos(directory: Path) -> list[tuple[str, np.ndarray]]:
    """opencv-doc's photos with people, for local looks only (licences not stated)."""
    out = []
    for name in ("messi5.jpg", "basketball1.png"):
        path = directory / name
        if path.is_file():
            out.append((f"{name} (opencv-doc, local only)", _decode(path.read_bytes())))
    return out


def draw(image: np.ndarray, caption: str, model: BlazePose, hog: HogPersonDetector
         ) -> np.ndarray:
    """One panel: HOG's box in red, BlazePose's box in green, its keypoints and bones."""
    pose = model(image)
    hog_box = hog(image)
    s = HEIGHT / image.shape[0]
    panel = cv2.resize(image, (round(image.shape[1] * s), HEIGHT), interpolation=cv2.INTER_AREA)
    panel = np.ascontiguousarray(panel)
    if hog_box is not None:
        x1, y1, x2, y2 = (round(v * s) for v in hog_box)
        cv2.rectangle(panel, (x1, y1), (x2, y2), (230, 40, 40), 2)
    if pose is not None:
        x1, y1, x2, y2 = (round(v * s) for v in pose.box)
        cv2.rectangle(panel, (x1, y1), (x2, y2), (40, 220, 60), 2)
        pts = pose.keypoints * s
        for a, b in BONES:
            i, j = BLAZEPOSE_NAMES.index(a), BLAZEPOSE_NAMES.index(b)
            if min(pose.visibility[i], pose.visibility[j]) >= 0.5:
                cv2.line(panel, tuple(np.round(pts[i]).astype(int)),
                         tuple(np.round(pts[j]).astype(int)), (255, 230, 0), 2, cv2.LINE_AA)
        for i, p in enumerate(pts):
            if pose.visibility[i] >= 0.5:
                cv2.circle(panel, tuple(np.round(p).astype(int)), 3, (0, 200, 255), -1,
                           cv2.LINE_AA)
    found = (f"BlazePose: {'person' if pose else 'none'}, "
             f"HOG: {'a box' if hog_box else 'none'}")
    bar = np.full((BAR, panel.shape[1], 3), 255, np.uint8)
    for k, text in enumerate((caption, found)):
        cv2.putText(bar, text, (4, 16 + 18 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return np.concatenate([panel, bar], axis=0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "keypoints_real.png")
    parser.add_argument("--skimage-wheel", type=Path, help="a scikit-image wheel to read from")
    parser.add_argument("--opencv-doc", type=Path, help="opencv-doc's examples/data folder")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    photos = licensed_photos(args.skimage_wheel)
    if args.opencv_doc is not None:
        if args.out.resolve().parent == (ROOT / "docs").resolve():
            parser.error("photos of unstated licence: write --out outside docs/")
        photos += local_photos(args.opencv_doc)
    if not photos:
        parser.error("no photo found")
    model, hog = BlazePose(), HogPersonDetector()
    panels = [draw(image, caption, model, hog) for caption, image in photos]
    gap = np.full((HEIGHT + BAR, 8, 3), 255, np.uint8)
    row = np.concatenate([p for panel in panels for p in (panel, gap)][:-1], axis=1)
    legend = np.full((26, row.shape[1], 3), 255, np.uint8)
    cv2.putText(legend, "green: BlazePose box + keypoints (visibility >= 0.5)   red: HOG box",
                (4, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    picture = np.concatenate([row, legend], axis=0)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    args.out.write_bytes(io.BytesIO(buf.tobytes()).getvalue())
    log.info("%s: %d photos, %dx%d", args.out, len(photos), picture.shape[1], picture.shape[0])


if __name__ == "__main__":
    main()
