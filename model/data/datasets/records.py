"""The official record format (reference §6): annotation pickles and the image store.

A record is one person in one camera image, a dict with at least ``image`` (a path relative to
``<root>/<source>/images.zip@/images/`` or ``<root>/<source>/images/``), ``joints_2d`` (17, 2)
full-image pixels, ``joints_3d_camera`` (17, 3) mm, ``joints_vis`` (17, 3) or (17,), ``center``
(2,) pixels, ``scale`` (2,) = box size / 200, ``camera_id``, ``source`` and the dataset's
grouping keys; training records add SMPL ``global_orient`` (1, 3, 3) or (3, 3) in that camera's
frame, ``body_pose`` (23, 3, 3) and ``betas`` (10,).
"""

import logging
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

ZIP_MARK = ".zip@"  # "<archive>.zip@/<member>" names a file inside an archive
REQUIRED_KEYS = ("image", "joints_2d", "joints_3d_camera", "joints_vis", "center", "scale",
                 "camera_id")
SMPL_KEYS = ("global_orient", "body_pose", "betas")

Record = dict[str, Any]


class DatasetError(ValueError):
    """Dataset files that are missing or not in the expected record format."""


def load_records(path: Path) -> list[Record]:
    """Read an annotation pickle: a list of record dicts.

    Only open pickles you trust: unpickling can run code.
    """
    if not path.is_file():
        raise DatasetError(f"annotation file {path} not found; see docs/data.md, 'Real datasets'")
    with path.open("rb") as f:
        records = pickle.load(f, encoding="latin1")  # latin1 reads Python 2 numpy pickles too
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        raise DatasetError(f"{path} must hold a list of dicts, got {type(records).__name__}")
    for i, rec in enumerate(records[:1] + records[-1:]):
        missing = [k for k in REQUIRED_KEYS if k not in rec]
        if missing:
            raise DatasetError(f"{path}: record {i} lacks keys {missing} (has {sorted(rec)})")
    logger.info("read %d records from %s", len(records), path)
    return records


def image_path(root: Path, source: str, image: str, zipped: bool) -> str:
    """The official image location: ``<root>/<source>/images.zip@/images/<image>`` or the folder."""
    if zipped:
        return f"{root / source / 'images.zip'}@/images/{image}"
    return str(root / source / "images" / image)


class ImageReader:
    """Decodes images from files or from ``archive.zip@/member`` paths, as RGB uint8.

    Zip archives are opened lazily, once per process: a DataLoader worker reopens them after
    fork or spawn instead of sharing the parent's file handle.
    """

    def __init__(self) -> None:
        self._archives: dict[str, zipfile.ZipFile] = {}
        self._pid = os.getpid()

    def __getstate__(self) -> dict[str, Any]:
        return {"_archives": {}, "_pid": -1}

    def _archive(self, path: str) -> zipfile.ZipFile:
        if self._pid != os.getpid():
            self._archives, self._pid = {}, os.getpid()
        archive = self._archives.get(path)
        if archive is None:
            if not os.path.isfile(path):
                raise DatasetError(f"image archive {path} not found")
            archive = self._archives[path] = zipfile.ZipFile(path, "r")
        return archive

    def read_bytes(self, path: str) -> bytes:
        """The encoded bytes of a file or of ``archive.zip@/member``."""
        if ZIP_MARK in path:
            archive, member = path.split("@", 1)
            try:
                return self._archive(archive).read(member.lstrip("/"))
            except KeyError:
                raise DatasetError(f"{member.lstrip('/')} is not in {archive}") from None
        try:
            return Path(path).read_bytes()
        except FileNotFoundError:
            raise DatasetError(f"image {path} not found") from None

    def read(self, path: str) -> np.ndarray:
        """(H, W, 3) uint8 RGB image, EXIF orientation ignored (as the official loader)."""
        import cv2  # not at module level: importing `model` must not import cv2

        data = np.frombuffer(self.read_bytes(path), np.uint8)
        bgr = cv2.imdecode(data, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
        if bgr is None:
            raise DatasetError(f"{path} is not a decodable image")
        rgb: np.ndarray = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return rgb

    def close(self) -> None:
        for archive in self._archives.values():
            archive.close()
        self._archives = {}
