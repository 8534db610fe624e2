"""Where the person is: a body cut by the frame, and how many people the detector found."""

from dataclasses import dataclass

import numpy as np

from model.inference.boxes import Box
from model.inference.locate import is_truncated, locate_person, within_image
from model.inference.outputs import ViewKeypoints
from model.keypoints.blazepose import choose_person, distinct_people
from model.keypoints.landmarks import Roi

W, H = 400, 300


@dataclass(frozen=True)
class _Pose:
    """A keypoint model's answer: a standing body from y = top to y = bottom, pixels."""

    top: float
    bottom: float
    people: int | None = 1
    score: float = 0.9
    detector_score: float | None = 0.8

    @property
    def keypoints(self) -> np.ndarray:
        y = np.linspace(self.top, self.bottom, 33)
        return np.stack([np.full(33, W / 2.0) + np.linspace(-20, 20, 33), y], -1)

    @property
    def visibility(self) -> np.ndarray:
        return np.full(33, 0.9)

    @property
    def presence(self) -> np.ndarray:
        return np.full(33, 0.9)

    @property
    def extent(self) -> Box:
        return (W / 2.0 - 30, self.top - 10, W / 2.0 + 30, self.bottom + 10)

    @property
    def box(self) -> Box:
        x1, y1, x2, y2 = self.extent
        return (max(0.0, x1), max(0.0, y1), min(float(W), x2), min(float(H), y2))


def _locate(pose: _Pose, given: Box | None = None):  # type: ignore[no-untyped-def]
    image = np.zeros((H, W, 3), np.uint8)
    return locate_person(image, given, (W, H), 0, lambda img, box=None: pose, None, True)


def test_a_cut_body_is_cropped_whole_and_its_points_outside_are_not_fitted() -> None:
    found = _locate(_Pose(top=20.0, bottom=560.0, people=2))
    assert found.box[3] == H and found.crop_box[3] == 570.0  # reported clipped, cropped whole
    assert found.truncated and found.people == 2 and found.source == "detected"
    assert found.keypoints is not None
    outside = found.keypoints.points[:, 1] > H - 0.5
    assert outside.any() and not outside.all()
    np.testing.assert_array_equal(found.keypoints.presence == 0.0, outside)


def test_a_whole_body_is_not_truncated() -> None:
    found = _locate(_Pose(top=20.0, bottom=280.0))
    assert not found.truncated and found.crop_box == found.box
    assert found.keypoints is not None and (found.keypoints.presence > 0).all()


def test_a_given_box_is_cropped_as_given_and_counts_nobody() -> None:
    given = (150.0, 10.0, 250.0, 290.0)
    found = _locate(_Pose(top=20.0, bottom=560.0, people=None), given)
    assert found.box == given and found.crop_box == given and found.people is None
    assert found.truncated  # the keypoints still say the body runs past the edge


def test_truncation_has_a_margin_for_points_on_the_edge() -> None:
    seen = ViewKeypoints(points=_Pose(20.0, H + 2.0).keypoints, visibility=np.ones(33),
                         presence=np.ones(33), score=0.9, detector_score=0.8)
    assert not is_truncated(seen, (W, H))  # 2 px past the edge: the edge's rounding
    assert is_truncated(seen, (W, H - 20))
    assert within_image(seen, (W, H)).presence[-1] == 0.0


def _person(x: float, y: float, side: float) -> tuple[np.ndarray, float]:
    """Alignment keypoints of a person whose region is `side` wide centred on (x, y)."""
    half = side / 2.0 / 1.25  # roi_from_alignment: size = 2 |kp1 - kp0| x 1.25
    return np.array([[x, y], [x, y - half], [x, y], [x, y - half / 2]]), 0.9


def test_the_largest_and_most_central_person_is_chosen() -> None:
    def rois(*people: tuple[np.ndarray, float]) -> list[Roi]:
        from model.keypoints.landmarks import roi_from_alignment

        return [roi_from_alignment(k[0], k[1]) for k, _ in people]

    centre, corner_big = _person(W / 2, H / 2, 100.0), _person(20.0, 20.0, 110.0)
    assert choose_person(rois(corner_big, centre), W, H) == 1  # a little larger, far off
    assert choose_person(rois(_person(W / 2, H / 2, 60.0), centre), W, H) == 1  # larger
    merged = distinct_people([centre, _person(W / 2 + 5, H / 2, 98.0), corner_big])
    assert len(merged) == 2  # the same person found twice (overlapping tiles) counts once
