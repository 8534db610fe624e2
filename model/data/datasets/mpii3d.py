"""MPI-INF-3DHP multi-view records (training set cameras), as the official loader reads them.

Cameras 0, 2, 6 and 7 become view slots 0-3; a group is one frame of one subject's sequence;
every 5th complete group is kept for both splits. Train records carry pseudo-GT SMPL fits.
"""

from model.data.datasets.common import DatasetSpec

SPEC = DatasetSpec(
    name="mpii3d",
    source="mpi_inf_3dhp",
    annot_files={"train": "mpi_inf_3dhp_train_new_all_views_pseudo.pkl",
                 "validation": "mpi_inf_3dhp_validation_new_all_views.pkl"},
    group_keys=("subject", "sequence", "image_id"),
    camera_slots={0: 0, 2: 1, 6: 2, 7: 3},
    every={"train": 5, "validation": 5},
)
