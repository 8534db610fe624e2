"""Refinement through the Predictor on a tiny network and body: a request's refined result does
not depend on its batch companions, it lowers the reprojection error of the keypoints it was
given, and a request without keypoints or without refinement is the network's own."""

import io

import numpy as np
import pytest
import torch
from PIL import Image

from model.inference import Predictor
from tests.support.images import person_image
from tests.support.keypoints import fake_keypoints
from tests.support.service import TINY_NETWORK, write_tiny_body


@pytest.fixture(scope="module")
def predictor(tmp_path_factory: pytest.TempPathFactory) -> Predictor:
    body = write_tiny_body(tmp_path_factory.mktemp("body") / "tiny_body.npz")
    plain = Predictor.from_files(body_model=body, network_config=TINY_NETWORK)
    return Predictor(plain.loaded, keypoints=fake_keypoints)


def _images(n: int, seed: int = 0) -> list[np.ndarray]:
    return [np.asarray(Image.open(io.BytesIO(person_image(seed=seed + i))).convert("RGB"))
            for i in range(n)]


def test_a_refined_request_does_not_depend_on_its_batch(predictor: Predictor) -> None:
    target = predictor.prepare(_images(3), [[10, 10, 150, 190], None, None], refine=True)
    others = [predictor.prepare(_images(v, seed=10 * v), refine=r)
              for v, r in ((1, True), (5, False), (2, True))]
    alone = predictor.run([target])[0]
    batched = predictor.run([others[0], target, *others[1:]])[1]
    assert alone.refinement is not None and batched.refinement is not None
    # Measured here (one thread): the network's float32 output moves with the batch (oneDNN's
    # kernels differ by batch size), the fit's start by up to 3.1e-6 (body_pose entries; betas
    # 4.8e-7, the fit camera's translation 8.9e-7 m). The fit is per request in float64
    # (tests/unit/refine test that exactly) and carries a change of its start at most 30x
    # (median 18x, 24 random 1e-6 perturbations of this batch's refined requests; 430-820x
    # before its steps were limited to 1 rad, model/refine/fit.py): body_pose differs by
    # 4.3e-5, betas by 4.4e-7, the full-image translation by 5.8e-4 m of 63-78 m (7e-6: its
    # depth is the fit camera's x15, CLIFF's focal over the fit's). Tolerance: twice the
    # bound, 2 x 30 x 3.1e-6 ~ 2e-4 absolute, and 2e-5 relative for the depths (3x 7e-6).
    tol = {"atol": 2e-4, "rtol": 2e-5}
    torch.testing.assert_close(torch.from_numpy(alone.betas), torch.from_numpy(batched.betas),
                               **tol)
    torch.testing.assert_close(torch.from_numpy(alone.body_pose),
                               torch.from_numpy(batched.body_pose), **tol)
    for a, b in zip(alone.views, batched.views, strict=True):
        torch.testing.assert_close(torch.from_numpy(a.full_image_camera.translation),
                                   torch.from_numpy(b.full_image_camera.translation), **tol)


def test_refinement_lowers_the_reprojection_error_it_reports(predictor: Predictor) -> None:
    rec = predictor.run([predictor.prepare(_images(3, seed=5), refine=True)])[0]
    report = rec.refinement
    assert report is not None and report.iterations > 0 and len(report.views) == 3
    for view in report.views:
        assert view.num_keypoints >= 6
        # an inconsistent view's camera is fitted alone to the other views' body, which may
        # explain it worse than the network's start did
        if view.applied and view.consistent:
            assert view.error_after_px is not None and view.error_before_px is not None
            assert view.error_after_px <= view.error_before_px
    assert rec.network_estimate is not None
    assert rec.network_estimate.global_orient_aa.shape == (3, 3)


def test_without_refinement_the_estimate_is_the_networks(predictor: Predictor) -> None:
    images = _images(2, seed=7)
    plain = predictor.run([predictor.prepare(images, [[5, 5, 150, 190]] * 2)])[0]
    refined = predictor.run([predictor.prepare(images, [[5, 5, 150, 190]] * 2, refine=True)])[0]
    assert plain.refinement is None and plain.network_estimate is None
    assert refined.network_estimate is not None
    np.testing.assert_allclose(refined.network_estimate.betas, plain.betas, atol=1e-9)
    np.testing.assert_allclose(refined.network_estimate.body_pose_aa, plain.body_pose_aa,
                               atol=1e-9)


def test_the_tiny_body_falls_back_to_its_joint_regressor(predictor: Predictor) -> None:
    stage = predictor.refiner
    assert stage is not None
    assert stage.refiner.num_points == len(stage.indices) == 14  # the points that name a joint


def test_legs_below_the_frame_start_from_the_priors_mean(predictor: Predictor) -> None:
    from model.geometry.rotation import axis_angle_to_matrix
    from model.keypoints.joint_map import BLAZEPOSE_NAMES
    from model.refine.priors import MEAN_LEGS_AA

    stage = predictor.refiner
    assert stage is not None and stage.complete_legs
    names = [BLAZEPOSE_NAMES[int(p)] for p in stage.indices]
    row = {n: names.index(n) for n in ("left_knee", "right_ankle")}
    below = [names.index(n) for n in ("right_ankle", "right_heel", "right_foot_index")
             if n in names]
    torch.manual_seed(0)
    pose = axis_angle_to_matrix(0.5 * torch.randn(2, 23, 3, dtype=torch.float64))
    points = torch.full((2, 3, len(names), 2), 100.0, dtype=torch.float64)
    confidence = torch.ones(2, 3, len(names), dtype=torch.float64)
    image_size = torch.full((2, 3, 2), 200.0, dtype=torch.float64)
    mask = torch.ones(2, 3, dtype=torch.bool)
    # request 0: no view sees the left knee confidently and view 0 puts it below the frame;
    # the right ankle, heel and toe are below the frame in view 1, unseen in view 0 and seen
    # only in a padded view
    confidence[0, :, row["left_knee"]] = 0.1
    points[0, 0, row["left_knee"], 1] = 300.0
    confidence[0, :2, below] = 0.0
    points[0, 1, below, 1] = 250.0
    mask[0, 2] = False
    # request 1: view 0 sees the left knee, the others put it below the frame; no view sees
    # the right ankle, heel or toe, but all are inside the image (hidden, not cut)
    confidence[1, 1:, row["left_knee"]] = 0.0
    points[1, 1:, row["left_knee"], 1] = 300.0
    confidence[1, :, below] = 0.0
    out = stage.unseen_legs_completed(pose, points, confidence, image_size, mask)
    mean = {r: axis_angle_to_matrix(torch.tensor(aa, dtype=torch.float64))
            for r, aa in MEAN_LEGS_AA.items()}
    changed = {0: 0, 4: 0, 7: 0, 10: 0}  # body_pose row -> request: left hip, right knee down
    for b in range(2):
        for r in range(23):
            expected = mean[r] if changed.get(r) == b else pose[b, r]
            torch.testing.assert_close(out[b, r], expected, msg=f"request {b}, row {r}")
