"""One multi-view dataset over the official record format; datasets differ only by `DatasetSpec`.

As the official loaders (reference §6): records whose ``camera_id`` is in the spec's camera map
get a view slot; records are grouped by the spec's key fields (first appearance order); only
complete groups (every slot present) are kept, then every n-th group of the split. Each group
yields a `MultiViewSample` of the configured view slots: square crops of the record box
(``center``, ``scale * 200`` wide), ImageNet-normalised; 3D joints in metres; 2D joints in
normalised crop coordinates with joints outside the crop set invisible; SMPL ground truth as
rotation matrices on the training split only.
"""

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from model.config import RealDataConfig
from model.data.collate import NUM_H36M_JOINTS, MultiViewSample
from model.data.crop import center_scale_box, crop_image, normalise_image, points_to_crop
from model.data.datasets.records import (
    SMPL_KEYS,
    DatasetError,
    ImageReader,
    Record,
    image_path,
    load_records,
)
from model.geometry.rotation import axis_angle_to_matrix

logger = logging.getLogger(__name__)

TRAIN_SPLIT = "train"  # the split with SMPL ground truth and training subsampling
SPLITS = (TRAIN_SPLIT, "validation")


@dataclass(frozen=True)
class DatasetSpec:
    """What tells one official multi-view dataset from another."""

    name: str  # config name: h36m | mpii3d | totalcapture
    source: str  # folder under the data root holding annot/ and the images
    annot_files: Mapping[str, str]  # split -> annotation pickle in <root>/<source>/annot/
    group_keys: tuple[str, ...]  # record fields that identify one instant
    camera_slots: Mapping[int, int]  # record camera_id -> view slot 0..V-1; others dropped
    every: Mapping[str, int]  # split -> keep every n-th complete group
    damaged: Callable[[Record], bool] | None = None  # records dropped unless with_damaged

    @property
    def num_slots(self) -> int:
        return len(self.camera_slots)


def group_views(
    records: Sequence[Record], spec: DatasetSpec, every: int, with_damaged: bool = False
) -> list[tuple[tuple[Any, ...], tuple[int, ...]]]:
    """Complete view groups as (key, record index per slot), every n-th kept.

    A later record with the same key and slot replaces an earlier one, as in the official code.
    """
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, rec in enumerate(records):
        slot = spec.camera_slots.get(int(rec["camera_id"]))
        if slot is None:
            continue
        if spec.damaged is not None and not with_damaged and spec.damaged(rec):
            continue
        try:
            key = tuple(rec[k] for k in spec.group_keys)
        except KeyError as e:
            raise DatasetError(f"{spec.name} record {i} lacks grouping key {e}") from None
        groups.setdefault(key, [-1] * spec.num_slots)[slot] = i
    complete = [(key, tuple(idx)) for key, idx in groups.items() if min(idx) >= 0]
    return complete[::every]


def _rotmats(value: Any, count: int, what: str) -> torch.Tensor:
    """(count, 3, 3) float32 from rotation matrices or axis-angle in any equivalent layout."""
    x = torch.as_tensor(np.asarray(value, dtype=np.float32))
    if x.numel() == count * 9:
        return x.reshape(count, 3, 3)
    if x.numel() == count * 3:
        return axis_angle_to_matrix(x.reshape(count, 3))
    raise DatasetError(f"SMPL {what} has {x.numel()} numbers; expected {count} rotations")


class MultiViewRecordDataset(Dataset[MultiViewSample]):
    """Human3.6M, MPI-INF-3DHP or TotalCapture groups as `MultiViewSample`s.

    Args:
        spec: the dataset's files, keys, camera map and subsampling.
        config: root, split, view slots, crop size, image store.
        records: already-loaded records (tests); read from the annotation file when None.
    """

    def __init__(
        self, spec: DatasetSpec, config: RealDataConfig, records: list[Record] | None = None
    ) -> None:
        if config.split not in SPLITS:
            raise DatasetError(f"split must be one of {SPLITS}, got {config.split!r}")
        bad = [v for v in config.views if not 0 <= v < spec.num_slots]
        if not config.views or bad or len(set(config.views)) != len(config.views):
            raise DatasetError(
                f"views must be distinct slots in 0..{spec.num_slots - 1}, got {config.views}"
            )
        if config.image_format not in ("auto", "zip", "folder"):
            raise DatasetError(f"image_format must be auto, zip or folder: {config.image_format}")
        if config.every < 0 or config.crop_size <= 0:
            raise DatasetError("every must be >= 0 and crop_size > 0")
        self.spec = spec
        self.config = config
        self.root = Path(config.root)
        self.is_train = config.split == TRAIN_SPLIT
        if records is None:
            name = config.annot_file or spec.annot_files[config.split]
            records = load_records(self.root / spec.source / "annot" / name)
        self.records = records
        every = config.every or spec.every[config.split]
        grouped = group_views(records, spec, every, config.with_damaged)
        self.keys = [key for key, _ in grouped]
        self.groups = [idx for _, idx in grouped]
        self._reader = ImageReader()
        self._zipped: dict[str, bool] = {}
        logger.info("%s %s: %d groups of %d views (every %d-th complete group)",
                    spec.name, config.split, len(self.groups), len(config.views), every)

    def __len__(self) -> int:
        return len(self.groups)

    def view_records(self, index: int) -> list[Record]:
        """The records of group `index` for the configured view slots, in their order."""
        group = self.groups[index]
        return [self.records[group[slot]] for slot in self.config.views]

    def _is_zipped(self, source: str) -> bool:
        if source not in self._zipped:
            fmt = self.config.image_format
            archive = self.root / source / "images.zip"
            self._zipped[source] = fmt == "zip" or (fmt == "auto" and archive.is_file())
        return self._zipped[source]

    def _view(self, rec: Record) -> dict[str, torch.Tensor]:
        source = str(rec.get("source", self.spec.source))
        image = self._reader.read(image_path(self.root, source, rec["image"],
                                             self._is_zipped(source)))
        s = self.config.crop_size
        transform = center_scale_box(rec["center"], rec["scale"], s)
        joints_px = points_to_crop(np.asarray(rec["joints_2d"], np.float64)[:, :2], transform)
        vis = np.asarray(rec["joints_vis"], np.float32).reshape(NUM_H36M_JOINTS, -1)[:, 0] > 0
        inside = (joints_px >= 0).all(-1) & (joints_px < s).all(-1)  # official: [0, S)
        return {
            "images": normalise_image(crop_image(image, transform)),
            "boxes": torch.tensor(transform.box_xyxy, dtype=torch.float32),
            "crop_matrix": torch.from_numpy(transform.matrix).float(),
            "image_size": torch.tensor([image.shape[1], image.shape[0]], dtype=torch.float32),
            "gt_joints3d": torch.from_numpy(
                np.asarray(rec["joints_3d_camera"], np.float32).reshape(NUM_H36M_JOINTS, 3)
                / 1000.0),  # mm -> m
            "gt_joints2d": torch.from_numpy((joints_px / s - 0.5).astype(np.float32)),
            "joints_vis": torch.from_numpy((vis & inside).astype(np.float32)),
        }

    def __getitem__(self, index: int) -> MultiViewSample:
        recs = self.view_records(index)
        views = [self._view(rec) for rec in recs]
        per_view = {k: torch.stack([v[k] for v in views]) for k in views[0]}
        has_smpl = self.is_train and all(k in rec for rec in recs for k in SMPL_KEYS)
        if has_smpl:
            # Body pose and shape do not depend on the camera; the first view's are used.
            global_orient = torch.cat([_rotmats(r["global_orient"], 1, "global_orient")
                                       for r in recs])  # (V, 3, 3)
            body_pose = _rotmats(recs[0]["body_pose"], 23, "body_pose")
            betas = torch.as_tensor(np.asarray(recs[0]["betas"], np.float32).reshape(-1))
            if betas.numel() != 10:
                raise DatasetError(f"SMPL betas have {betas.numel()} numbers; expected 10")
        else:
            global_orient = torch.zeros(len(recs), 3, 3)
            body_pose = torch.zeros(23, 3, 3)
            betas = torch.zeros(10)
        return MultiViewSample(
            **per_view,
            gt_betas=betas,
            gt_body_pose=body_pose,
            gt_global_orient=global_orient,
            has_smpl=torch.tensor(has_smpl),
            has_joints3d=torch.tensor(True),
        )
