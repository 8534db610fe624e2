import cv2
import numpy as np
import pytest
import torch

from model.data.crop import (
    CropError,
    CropTransform,
    apply_affine,
    center_scale_box,
    crop_image,
    denormalise_image,
    from_normalised,
    full_to_normalised,
    invert_affine,
    normalise_image,
    normalised_to_full,
    points_to_crop,
    points_to_full,
    square_box,
    to_normalised,
)
from model.geometry.camera import (
    crop_intrinsics_in_full_image,
    perspective_projection,
    project_to_crop,
)


def _official_matrix(center: np.ndarray, side: float, out: int) -> np.ndarray:
    """SimpleBaselines' three-point construction at rotation 0, written out for the test."""
    src = np.array([center, center + [0.0, -side / 2], center + [-side / 2, -side / 2]])
    dst = np.array([[out / 2, out / 2], [out / 2, 0.0], [0.0, 0.0]])
    return cv2.getAffineTransform(src.astype(np.float32), dst.astype(np.float32))


def test_matrix_matches_the_official_affine() -> None:
    t = center_scale_box([512.3, 401.7], [1.37, 9.0], 256)
    expected = _official_matrix(np.array(t.center), 1.37 * 200, 256)
    np.testing.assert_allclose(t.matrix, expected, rtol=1e-5, atol=1e-3)
    assert t.size == pytest.approx(274.0)  # only the width sets the square


def test_points_round_trip_exactly() -> None:
    t = CropTransform((321.5, 210.25), 187.0, 192)
    p = np.random.default_rng(0).uniform(-500, 1500, size=(5, 17, 2))
    np.testing.assert_allclose(points_to_full(points_to_crop(p, t), t), p, rtol=0, atol=1e-9)
    pt = torch.from_numpy(p).float()
    back = points_to_full(points_to_crop(pt, t), t)
    assert back.dtype == torch.float32
    torch.testing.assert_close(back, pt, rtol=3e-7, atol=1e-5)  # float32 ulps
    full = np.concatenate([t.matrix, [[0, 0, 1]]]) @ np.concatenate([t.inverse_matrix, [[0, 0, 1]]])
    np.testing.assert_allclose(full, np.eye(3), atol=1e-12)


def test_box_centre_and_corners_land_on_the_crop() -> None:
    t = CropTransform((100.0, 50.0), 40.0, 256)
    x1, y1, x2, y2 = t.box_xyxy
    corners = np.array([[x1, y1], [x2, y2], [100.0, 50.0]])
    np.testing.assert_allclose(points_to_crop(corners, t), [[0, 0], [256, 256], [128, 128]])


def test_crop_places_image_content_where_points_to_crop_says() -> None:
    image = np.zeros((80, 100, 3), np.uint8)
    image[40, 30] = (255, 200, 100)  # row y=40, column x=30
    t = CropTransform((30.0, 40.0), 32.0, 32)  # zoom 1, integer shift: bilinear is exact
    crop = crop_image(image, t)
    u, v = points_to_crop(np.array([30.0, 40.0]), t)
    assert crop.shape == (32, 32, 3)
    assert tuple(crop[int(v), int(u)]) == (255, 200, 100)
    assert int((crop.sum(-1) > 0).sum()) == 1

    big = crop_image(image, CropTransform((30.0, 40.0), 32.0, 128))  # zoom 4
    u, v = points_to_crop(np.array([30.0, 40.0]), big_t := CropTransform((30.0, 40.0), 32.0, 128))
    iy, ix = np.unravel_index(big[..., 0].argmax(), big.shape[:2])
    assert abs(ix - u) <= 0.5 and abs(iy - v) <= 0.5
    assert big_t.zoom == 4.0


def test_shrinking_averages_instead_of_sampling() -> None:
    # A one-pixel checkerboard read at zoom 1/4: bilinear sampling would give 0s and 255s,
    # an anti-aliased reduction gives flat grey.
    yy, xx = np.mgrid[:400, :400]
    board = (((xx + yy) % 2) * 255).astype(np.uint8)
    image = np.repeat(board[..., None], 3, axis=2)
    crop = crop_image(image, CropTransform((200.3, 199.6), 256.0, 64))
    assert crop.shape == (64, 64, 3)
    assert abs(float(crop.mean()) - 127.5) < 2 and int(crop.max()) - int(crop.min()) <= 8


def test_shrinking_keeps_content_where_points_to_crop_says() -> None:
    image = np.zeros((300, 400, 3), np.uint8)
    image[148:153, 98:103] = 255  # a 5x5 blob centred on x=100, y=150
    t = CropTransform((130.7, 170.2), 200.0, 50)  # zoom 1/4, off-grid centre
    crop = crop_image(image, t)[..., 0].astype(np.float64)
    v, u = np.mgrid[:50, :50]
    centroid = np.array([(u * crop).sum(), (v * crop).sum()]) / crop.sum()
    np.testing.assert_allclose(centroid, points_to_crop(np.array([100.0, 150.0]), t), atol=0.1)


def test_a_box_beside_the_image_gives_only_border() -> None:
    image = np.full((40, 40, 3), 200, np.uint8)
    crop = crop_image(image, CropTransform((500.0, 500.0), 100.0, 16), border_value=3)
    assert (crop == 3).all()


def test_box_partly_outside_is_padded_with_the_constant() -> None:
    image = np.random.default_rng(1).integers(1, 255, size=(60, 50, 3), dtype=np.uint8)
    t = CropTransform((0.0, 0.0), 40.0, 40)  # centred on the top-left corner, zoom 1
    crop = crop_image(image, t, border_value=7)
    assert (crop[:19, :] == 7).all() and (crop[:, :19] == 7).all()
    np.testing.assert_array_equal(crop[20:, 20:], image[:20, :20])


def test_normalised_coordinates_do_not_depend_on_crop_size() -> None:
    p = np.random.default_rng(2).uniform(0, 1000, size=(17, 2))
    ref = full_to_normalised(p, CropTransform((500.0, 400.0), 300.0, 256))
    for s in (64, 128, 256, 384):
        t = CropTransform((500.0, 400.0), 300.0, s)
        n = to_normalised(points_to_crop(p, t), s)
        np.testing.assert_allclose(n, ref, atol=1e-12)
        np.testing.assert_allclose(from_normalised(n, s), points_to_crop(p, t), atol=1e-9)
        np.testing.assert_allclose(normalised_to_full(n, t), p, atol=1e-9)


def test_crop_camera_is_exact_in_the_full_image() -> None:
    torch.manual_seed(0)
    t = CropTransform((812.4, 377.9), 415.0, 128)
    points = torch.randn(2, 17, 3, dtype=torch.float64) * 0.3
    cam_t = torch.tensor([[0.1, -0.2, 40.0], [0.0, 0.05, 55.0]], dtype=torch.float64)
    normalised = project_to_crop(points, cam_t)  # (2, 17, 2) in the 256 convention
    k = crop_intrinsics_in_full_image(torch.tensor(t.center, dtype=torch.float64),
                                      torch.tensor(t.size, dtype=torch.float64))
    full = perspective_projection(points, cam_t, float(k[0, 0]), camera_center=k[:2, 2])
    torch.testing.assert_close(normalised_to_full(normalised, t), full, rtol=0, atol=1e-9)


def test_square_box_encloses_with_padding() -> None:
    t = square_box([10.0, 20.0, 50.0, 120.0], 256, expand=1.2)
    assert t.center == (30.0, 70.0) and t.size == pytest.approx(120.0)
    x1, y1, x2, y2 = t.box_xyxy
    assert x1 <= 10 and y1 <= 20 and x2 >= 50 and y2 >= 120
    assert square_box([0, 0, 10, 4], 64, expand=1.0).size == 10.0
    with pytest.raises(CropError):
        square_box([5, 5, 5, 9], 256)
    with pytest.raises(CropError):
        CropTransform((0.0, 0.0), 0.0, 256)


def test_crop_rejects_non_rgb_uint8() -> None:
    with pytest.raises(CropError, match="uint8"):
        crop_image(np.zeros((8, 8, 3), np.float32), CropTransform((4.0, 4.0), 8.0, 8))


def test_image_normalisation_round_trips() -> None:
    crop = np.random.default_rng(3).integers(0, 256, size=(2, 16, 12, 3), dtype=np.uint8)
    x = normalise_image(crop)
    assert x.shape == (2, 3, 16, 12) and x.dtype == torch.float32
    np.testing.assert_array_equal(denormalise_image(x), crop)
    grey = np.broadcast_to(np.array([124, 116, 104], np.uint8), (4, 4, 3))  # ~ ImageNet mean
    assert normalise_image(grey).abs().max() < 0.01


def test_batched_affine_matches_points_to_crop() -> None:
    ts = [CropTransform((100.0, 80.0), 50.0, 256), CropTransform((-3.0, 7.5), 12.0, 64)]
    m = torch.tensor(np.stack([t.matrix for t in ts]))  # (2, 2, 3)
    p = torch.rand(2, 17, 2, dtype=torch.float64) * 200
    expected = torch.stack([points_to_crop(p[i], t) for i, t in enumerate(ts)])
    torch.testing.assert_close(apply_affine(p, m), expected)
    torch.testing.assert_close(apply_affine(expected, invert_affine(m)), p)
    inv = torch.tensor(np.stack([t.inverse_matrix for t in ts]))
    torch.testing.assert_close(invert_affine(m), inv)
