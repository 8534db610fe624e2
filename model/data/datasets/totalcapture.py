"""TotalCapture in the TotalCapture-Toolbox record format, as the official loader reads it.

The even cameras 0, 2, 4, 6 (cameras 1, 3, 5, 7 counting from one) become view slots 0-3;
train keeps every 5th complete group, validation every 10th. The records carry 17 joint slots
although TotalCapture has no nose (slot 9); train records carry pseudo-GT SMPL fits.
"""

from model.data.datasets.common import DatasetSpec

SPEC = DatasetSpec(
    name="totalcapture",
    source="totalcapture",
    annot_files={"train": "totalcapture_train_new_17_pseudo.pkl",
                 "validation": "totalcapture_validation_new_17.pkl"},
    group_keys=("subject", "action", "subaction", "image_id"),
    camera_slots={0: 0, 2: 1, 4: 2, 6: 3},
    every={"train": 5, "validation": 10},
)
