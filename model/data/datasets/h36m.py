"""Human3.6M in the H36M-Toolbox record format, as the official multi-view loader reads it.

Train: S1, S5, S6, S7, S8 every 5th frame with MoSh SMPL fits (PyMAF's release, rotation
matrices); validation: S9, S11, every 64th complete 4-view group. Cameras 0-3 are the slots.
"""

from model.data.datasets.common import DatasetSpec
from model.data.datasets.records import Record

# (action, subaction) of S9 with damaged videos: Greeting-2, SittingDown-2, Waiting-1
# (as epipolar-transformers and the official code).
DAMAGED_S9 = frozenset({(5, 2), (10, 2), (13, 1)})


def is_damaged(record: Record) -> bool:
    """True for records of the three damaged S9 sequences."""
    return int(record["subject"]) == 9 and (
        (int(record["action"]), int(record["subaction"])) in DAMAGED_S9
    )


SPEC = DatasetSpec(
    name="h36m",
    source="h36m",
    annot_files={"train": "h36m_train_with_mosh_sample_5_rot.pkl",
                 "validation": "h36m_validation.pkl"},
    group_keys=("subject", "action", "subaction", "image_id"),
    camera_slots={0: 0, 1: 1, 2: 2, 3: 3},
    every={"train": 1, "validation": 64},
    damaged=is_damaged,
)
