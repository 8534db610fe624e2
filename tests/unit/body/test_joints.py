"""Joint vocabularies: tree order, flips, the official J19 -> H36M map."""

from model.body.joints import (
    H36M_FLIP,
    H36M_FROM_J19,
    H36M_JOINT_NAMES,
    SMPL_FLIP,
    SMPL_JOINT_NAMES,
    SMPL_PARENTS,
)


def test_tree_is_topologically_ordered() -> None:
    assert len(SMPL_JOINT_NAMES) == len(SMPL_PARENTS) == 24
    assert SMPL_PARENTS[0] == -1
    assert all(0 <= p < j for j, p in enumerate(SMPL_PARENTS) if j)
    assert SMPL_JOINT_NAMES[SMPL_PARENTS[SMPL_JOINT_NAMES.index("left_wrist")]] == "left_elbow"


def test_flips_swap_sides_and_are_involutions() -> None:
    for names, flip in ((SMPL_JOINT_NAMES, SMPL_FLIP), (H36M_JOINT_NAMES, H36M_FLIP)):
        assert sorted(flip) == list(range(len(names)))
        assert all(flip[flip[i]] == i for i in range(len(names)))
        for i, name in enumerate(names):
            mirrored = name.replace("left", "@").replace("right", "left").replace("@", "right")
            assert names[flip[i]] == mirrored
    assert H36M_FLIP == (0, 4, 5, 6, 1, 2, 3, 7, 8, 9, 10, 14, 15, 16, 11, 12, 13)


def test_h36m_order_and_j19_map() -> None:
    assert H36M_JOINT_NAMES[:4] == ("pelvis", "right_hip", "right_knee", "right_ankle")
    assert H36M_JOINT_NAMES[9:11] == ("nose", "head")
    assert len(H36M_FROM_J19) == 17 and len(set(H36M_FROM_J19)) == 17
    assert max(H36M_FROM_J19) == 18
