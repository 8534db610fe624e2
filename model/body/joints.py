"""Joint vocabularies: SMPL's 24-joint tree and the Human3.6M 17-joint evaluation set.

Left means the body's own left, which is +x in SMPL's canonical frame (y up, facing +z).
"""

SMPL_JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
)

# Kinematic tree: SMPL_PARENTS[j] is the parent of joint j; the root's parent is -1.
# Parents always precede their children, so one forward pass over the list composes transforms.
SMPL_PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21,
)  # fmt: skip

NUM_SMPL_JOINTS = len(SMPL_JOINT_NAMES)  # 24, the root included
NUM_BODY_JOINTS = NUM_SMPL_JOINTS - 1  # 23, the joints that `body_pose` rotates

# Human3.6M's 17 evaluation joints in the order the datasets and the official code use.
# "nose" is the jaw point of SMPL_to_J19 (H36M has no nose marker; the slot keeps its name).
H36M_JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "right_hip",
    "right_knee",
    "right_ankle",
    "left_hip",
    "left_knee",
    "left_ankle",
    "spine",
    "neck",
    "nose",
    "head",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
)

NUM_H36M_JOINTS = len(H36M_JOINT_NAMES)  # 17

# The official code takes H36M-17 as these rows of the 19-joint `SMPL_to_J19.pkl` regressor.
H36M_FROM_J19: tuple[int, ...] = (14, 2, 1, 0, 3, 4, 5, 16, 12, 17, 18, 9, 10, 11, 8, 7, 6)
NUM_J19_JOINTS = 19


def _flip_permutation(names: tuple[str, ...]) -> tuple[int, ...]:
    """Index of each joint's mirror image (left <-> right); centre joints map to themselves."""
    index = {name: i for i, name in enumerate(names)}
    perm = []
    for name in names:
        if name.startswith("left_"):
            perm.append(index["right_" + name[len("left_") :]])
        elif name.startswith("right_"):
            perm.append(index["left_" + name[len("right_") :]])
        else:
            perm.append(index[name])
    return tuple(perm)


# Left-right flip permutations: joints_flipped = joints[..., FLIP, :] with x negated.
SMPL_FLIP: tuple[int, ...] = _flip_permutation(SMPL_JOINT_NAMES)
H36M_FLIP: tuple[int, ...] = _flip_permutation(H36M_JOINT_NAMES)
