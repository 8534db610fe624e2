"""A stand-in for the keypoint model: keypoints that depend only on the image."""

import numpy as np

from model.inference.detection import Pose
from model.keypoints.joint_map import NUM_BLAZEPOSE


class FakePose:
    """Keypoints that depend only on the image: 33 points spread over its middle."""

    def __init__(self, image: np.ndarray, box: object) -> None:
        h, w = image.shape[:2]
        rng = np.random.default_rng(int(image.sum()) % 2**32)
        self.keypoints = np.stack([rng.uniform(0.3 * w, 0.7 * w, NUM_BLAZEPOSE),
                                   rng.uniform(0.1 * h, 0.9 * h, NUM_BLAZEPOSE)], -1)
        self.visibility = np.full(NUM_BLAZEPOSE, 0.9)
        self.presence = np.full(NUM_BLAZEPOSE, 0.95)
        self.score = 0.9
        self.detector_score = None if box is not None else 0.8
        self.box = (0.25 * w, 0.05 * h, 0.75 * w, 0.95 * h)
        self.extent = self.box
        self.people = None if box is not None else 1


def fake_keypoints(image: np.ndarray, box: object = None) -> Pose:
    return FakePose(image, box)
