"""BlazePose's pitch correction: its features, its image frame, and the shipped coefficients."""

import math

import numpy as np
import torch

from model.data.rig import look_at
from model.keypoints.joint_map import BLAZEPOSE_NAMES, load_joint_map
from model.keypoints.pitch_correction import (
    NUM_FEATURES,
    PitchCorrection,
    features,
    image_frame,
    load_pitch_correction,
)


def camera_orient(elevation_deg: float, azimuth_deg: float = 0.0, roll_deg: float = 0.0
                  ) -> torch.Tensor:
    """The camera-frame root orientation of an upright body (world = body frame) seen by a
    camera at this elevation and azimuth (0: in front of it), rolled about its axis."""
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    position = 4.0 * np.array([math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)])
    rot = look_at(position, np.zeros(3), math.radians(roll_deg))
    return torch.from_numpy(rot)


def test_features_read_the_cameras_height_and_the_bodys_facing() -> None:
    for elevation in (0.0, 30.0, 70.0):
        phi = features(camera_orient(elevation))
        t = math.sin(math.radians(elevation))
        torch.testing.assert_close(phi, torch.tensor([1.0, t, t * t, -math.cos(math.radians(
            elevation)), -t * math.cos(math.radians(elevation))], dtype=torch.float64))
    # seen from behind, the body faces away from the camera
    assert float(features(camera_orient(20.0, azimuth_deg=180.0))[3]) > 0.9


def test_image_frame_turns_with_the_cameras_roll() -> None:
    side, up = image_frame(camera_orient(45.0))
    torch.testing.assert_close(up, torch.tensor([0.0, -1.0], dtype=torch.float64))
    torch.testing.assert_close(side, torch.tensor([1.0, 0.0], dtype=torch.float64))
    _, up_rolled = image_frame(camera_orient(45.0, roll_deg=30.0))
    angle = math.degrees(math.atan2(float(up_rolled[0]), -float(up_rolled[1])))
    assert abs(abs(angle) - 30.0) < 1e-6


def test_a_known_pitch_bias_is_undone() -> None:
    """Points drawn too high in the image by 0.1 x t view sizes (a torso seen as if from the
    front) come back to the truth, whatever the camera's roll; a level view is not moved."""
    k = 3
    coef = torch.zeros(k, 2, NUM_FEATURES, dtype=torch.float64)
    coef[:, 1, 1] = -0.1  # the truth lies 0.1 t view sizes below (against "up") the point
    corr = PitchCorrection(tuple(range(k)), coef, torch.zeros(k, dtype=torch.bool))
    truth = torch.tensor([[500.0, 400.0], [520.0, 600.0], [480.0, 700.0]], dtype=torch.float64)
    size = torch.tensor(300.0, dtype=torch.float64)
    for roll in (0.0, 25.0):
        go = camera_orient(60.0, roll_deg=roll)
        _, up = image_frame(go)
        biased = truth + 0.1 * math.sin(math.radians(60.0)) * 300.0 * up
        assert float((biased - truth).norm(dim=-1).min()) > 20.0
        torch.testing.assert_close(corr.correct(biased, go, size), truth)
        torch.testing.assert_close(corr.correct(biased, go, size, strength=0.0), biased)
    level = camera_orient(0.0)
    torch.testing.assert_close(corr.correct(truth, level, size), truth)


def test_shipped_correction_shortens_the_torso_seen_from_above() -> None:
    """BlazePose draws a torso seen from above longer than it is: the fitted shift brings
    the shoulders and the hips closer along the body's image axis, more from higher up."""
    corr = load_pitch_correction()
    assert corr.indices == load_joint_map().indices
    assert corr.coefficients.shape == (len(corr.indices), 2, NUM_FEATURES)
    rows = {BLAZEPOSE_NAMES[p]: r for r, p in enumerate(corr.indices)}
    size = torch.tensor(1.0, dtype=torch.float64)

    def torso_change(elevation: float) -> float:
        shift = corr.shift(camera_orient(elevation), size)  # (K, 2) view sizes
        _, up = image_frame(camera_orient(elevation))
        along = shift @ up
        shoulders = 0.5 * (along[rows["left_shoulder"]] + along[rows["right_shoulder"]])
        hips = 0.5 * (along[rows["left_hip"]] + along[rows["right_hip"]])
        return float(shoulders - hips)  # < 0: the torso is made shorter

    assert torso_change(65.0) < -0.01
    assert torso_change(65.0) < torso_change(10.0)


def test_the_predictors_stage_corrects_blazeposes_points() -> None:
    """The detector settings switch the correction on; it is off where asked."""
    from model.body.smpl import load_default_body
    from model.inference.refinement import KeypointStage, detector_refine_config
    from model.refine import RefineConfig

    body = load_default_body()
    assert detector_refine_config().keypoint_correction == 1.0
    stage = KeypointStage(body)
    assert stage.correction is not None
    assert stage.correction.indices == tuple(int(i) for i in stage.indices)
    assert KeypointStage(body, config=RefineConfig()).correction is None
