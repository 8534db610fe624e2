"""Person box and 2D/3D keypoints from MediaPipe's BlazePose on LiteRT (real-photo trained).

    from model.keypoints import BlazePose
    pose = BlazePose()(image)              # image (H, W, 3) uint8 RGB; or pose(image, box)
    pose.box, pose.keypoints, pose.visibility   # (x1, y1, x2, y2) px, (33, 2) px, (33,)

`runtime` (LiteRT, one interpreter per thread), `detector` and `landmarks` (MediaPipe's pre-
and post-processing, written here), `blazepose` (the two stages), `joint_map` (BlazePose's
points on the body). LiteRT is imported only when a model first runs.
"""

from model.keypoints.blazepose import BlazePose, KeypointConfig, KeypointInputError, PoseResult
from model.keypoints.joint_map import JointMap, blazepose_regressor, load_joint_map

__all__ = ["BlazePose", "JointMap", "KeypointConfig", "KeypointInputError", "PoseResult",
           "blazepose_regressor", "load_joint_map"]
