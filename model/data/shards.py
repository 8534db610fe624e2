"""Sharded storage of synthetic samples: WebDataset-style tars, an index per shard, a manifest.

A dataset directory holds::

    manifest.json            format, the generating SynthConfig, shard list, per-sample view counts
    shard-00000.tar          members  <key>.json  <key>.arrays.safetensors  <key>.crop00.jpg ...
    shard-00000.index.json   byte offset and size of every member, for random access

Each sample is a WebDataset group (members share the key ``sample-<index:08d>``): its metadata
as JSON, its ground-truth arrays as one safetensors blob, one JPEG crop per view and, when
generated with full images, one full JPEG per view. Tar headers carry no time, owner or
permissions, so the same samples give the same bytes. `SyntheticMultiView` reads members by
offset (``os.pread``), so any sample, and any subset of its views, loads without scanning.
"""

import io
import json
import logging
import os
import tarfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.numpy import load as load_safetensors
from safetensors.numpy import save as save_safetensors
from torch.utils.data import Dataset

from model.data.collate import MultiViewSample
from model.data.crop import CropTransform, normalise_image

logger = logging.getLogger(__name__)

FORMAT = "uhmr-synth/1"
MANIFEST = "manifest.json"


class ShardError(ValueError):
    """A dataset directory or shard that cannot be read (missing, wrong format, truncated)."""


def sample_key(index: int) -> str:
    return f"sample-{index:08d}"


def shard_name(shard: int) -> str:
    return f"shard-{shard:05d}"


@dataclass
class SampleRecord:
    """One generated sample as it is stored."""

    index: int
    meta: dict[str, Any]  # JSON-ready: family, num_views, crop size, ...
    arrays: dict[str, np.ndarray]  # ground truth and cameras (see synthetic.py)
    crops: list[bytes]  # one JPEG per view
    full_images: list[bytes] = field(default_factory=list)  # one JPEG per view, or none

    @property
    def key(self) -> str:
        return sample_key(self.index)


def _add(tar: tarfile.TarFile, name: str, data: bytes) -> tuple[int, int]:
    info = tarfile.TarInfo(name)
    info.size = len(data)
    info.mtime = 0
    info.mode = 0o644
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    header = len(info.tobuf(tar.format, tar.encoding, tar.errors))
    start = tar.offset
    tar.addfile(info, io.BytesIO(data))
    return start + header, len(data)


def write_shard(directory: Path, shard: int, records: list[SampleRecord]) -> dict[str, Any]:
    """Write one tar shard and its index; returns the shard's manifest entry."""
    name = shard_name(shard)
    entries = []
    with tarfile.open(directory / f"{name}.tar", "w", format=tarfile.USTAR_FORMAT) as tar:
        for rec in records:
            meta = json.dumps(rec.meta, sort_keys=True).encode()
            members: dict[str, Any] = {
                "json": _add(tar, f"{rec.key}.json", meta),
                "arrays": _add(tar, f"{rec.key}.arrays.safetensors", save_safetensors(rec.arrays)),
                "crop": [_add(tar, f"{rec.key}.crop{v:02d}.jpg", b)
                         for v, b in enumerate(rec.crops)],
            }
            if rec.full_images:
                members["full"] = [_add(tar, f"{rec.key}.full{v:02d}.jpg", b)
                                   for v, b in enumerate(rec.full_images)]
            entries.append({"key": rec.key, "num_views": len(rec.crops), "members": members})
    index_text = json.dumps({"tar": f"{name}.tar", "samples": entries}, sort_keys=True)
    (directory / f"{name}.index.json").write_text(index_text)
    return {
        "tar": f"{name}.tar",
        "index": f"{name}.index.json",
        "first_index": records[0].index if records else 0,
        "num_views": [len(r.crops) for r in records],
        "bytes": (directory / f"{name}.tar").stat().st_size,
    }


def write_manifest(directory: Path, config: dict[str, Any], shards: list[dict[str, Any]]
                   ) -> dict[str, Any]:
    """Write manifest.json for `shards` (in order); returns it."""
    num_samples = sum(len(s["num_views"]) for s in shards)
    manifest = {
        "format": FORMAT,
        "config": config,
        "num_samples": num_samples,
        "num_views_total": sum(sum(s["num_views"]) for s in shards),
        "bytes": sum(s["bytes"] for s in shards),
        "shards": shards,
    }
    (directory / MANIFEST).write_text(json.dumps(manifest, indent=1, sort_keys=True))
    return manifest


def read_manifest(directory: str | Path) -> dict[str, Any]:
    """The manifest of a dataset directory written by `uhmr synth`."""
    path = Path(directory) / MANIFEST
    if not path.is_file():
        raise ShardError(f"{path} not found: point at a directory written by `uhmr synth`")
    manifest: dict[str, Any] = json.loads(path.read_text())
    if manifest.get("format") != FORMAT:
        raise ShardError(f"{path}: format {manifest.get('format')!r}, expected {FORMAT!r}")
    return manifest


@dataclass
class StoredSample:
    """A sample's stored content, decoded: what `SyntheticMultiView` builds tensors from."""

    meta: dict[str, Any]
    arrays: dict[str, np.ndarray]
    crops: list[np.ndarray]  # (S, S, 3) uint8 RGB per requested view
    full_images: list[np.ndarray]  # (H, W, 3) uint8 RGB per requested view, if stored/asked


def decode_jpeg(data: bytes) -> np.ndarray:
    """JPEG bytes -> (H, W, 3) uint8 RGB."""
    import cv2

    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ShardError("a stored image is not a decodable JPEG")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


class ShardReader:
    """Random access to the samples of a dataset directory (one open file per shard)."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self.manifest = read_manifest(self.directory)
        self._locate: list[tuple[int, int]] = []  # dataset index -> (shard, position)
        self.view_counts: list[int] = []
        for s, shard in enumerate(self.manifest["shards"]):
            for pos, count in enumerate(shard["num_views"]):
                self._locate.append((s, pos))
                self.view_counts.append(int(count))
        self._indexes: dict[int, list[dict[str, Any]]] = {}
        self._files: dict[int, int] = {}
        self._pid = os.getpid()

    def __len__(self) -> int:
        return len(self._locate)

    def _fd(self, shard: int) -> int:
        if self._pid != os.getpid():  # a forked DataLoader worker opens its own files
            self._files, self._pid = {}, os.getpid()
        if shard not in self._files:
            path = self.directory / self.manifest["shards"][shard]["tar"]
            try:
                self._files[shard] = os.open(path, os.O_RDONLY)
            except OSError as exc:
                raise ShardError(f"cannot open shard {path}: {exc}") from exc
        return self._files[shard]

    def _entry(self, index: int) -> tuple[int, dict[str, Any]]:
        if not 0 <= index < len(self._locate):
            raise IndexError(f"sample {index} out of range 0..{len(self._locate) - 1}")
        shard, pos = self._locate[index]
        if shard not in self._indexes:
            path = self.directory / self.manifest["shards"][shard]["index"]
            self._indexes[shard] = json.loads(path.read_text())["samples"]
        return shard, self._indexes[shard][pos]

    def _read(self, shard: int, location: list[int]) -> bytes:
        offset, size = location
        data = os.pread(self._fd(shard), size, offset)
        if len(data) != size:
            raise ShardError(f"shard {shard} is truncated at byte {offset}")
        return data

    def load(self, index: int, views: list[int] | None = None, full_images: bool = False
             ) -> StoredSample:
        """Decode sample `index`; per-view arrays and images restricted to `views` (in order)."""
        shard, entry = self._entry(index)
        members = entry["members"]
        count = entry["num_views"]
        views = list(range(count)) if views is None else list(views)
        if any(not 0 <= v < count for v in views):
            raise IndexError(f"sample {index} has {count} views, asked for {views}")
        meta = json.loads(self._read(shard, members["json"]))
        arrays = load_safetensors(self._read(shard, members["arrays"]))
        per_view = set(meta["per_view_arrays"])
        arrays = {k: (a[views] if k in per_view else a) for k, a in arrays.items()}
        crops = [decode_jpeg(self._read(shard, members["crop"][v])) for v in views]
        fulls = []
        if full_images:
            if "full" not in members:
                raise ShardError(f"{self.directory} was generated without full images")
            fulls = [decode_jpeg(self._read(shard, members["full"][v])) for v in views]
        return StoredSample(meta=meta, arrays=arrays, crops=crops, full_images=fulls)

    def close(self) -> None:
        if self._pid == os.getpid():
            for fd in self._files.values():
                os.close(fd)
        self._files = {}


class SyntheticMultiView(Dataset[MultiViewSample]):
    """`uhmr synth` output as a torch Dataset of `MultiViewSample` (every view, or a subset).

    Args:
        root: the dataset directory (holds manifest.json).
        image_size: side of the crops handed to the network, pixels; the stored crops are
            resized when it differs; None keeps the stored size.
    """

    def __init__(self, root: str | Path, image_size: int | None = None) -> None:
        self.reader = ShardReader(root)
        self.config: dict[str, Any] = self.reader.manifest["config"]
        self.stored_size = int(self.config["crop_size"])
        self.image_size = image_size or self.stored_size

    def __len__(self) -> int:
        return len(self.reader)

    def num_views(self, index: int) -> int:
        """Views of sample `index`, from the manifest (no decoding)."""
        return self.reader.view_counts[index]

    def __getitem__(self, index: int) -> MultiViewSample:
        return self.load_views(index, None)

    def load_views(self, index: int, views: list[int] | None) -> MultiViewSample:
        """Sample `index` with only `views` (in that order) decoded; None = all."""
        import cv2

        stored = self.reader.load(index, views)
        a = stored.arrays
        crops = stored.crops
        if self.image_size != self.stored_size:
            crops = [cv2.resize(c, (self.image_size, self.image_size),
                                interpolation=cv2.INTER_AREA) for c in crops]
        transforms = [CropTransform((float(c[0]), float(c[1])), float(s), self.image_size)
                      for c, s in zip(a["crop_center"], a["crop_side"], strict=True)]
        boxes = np.array([t.box_xyxy for t in transforms], dtype=np.float32).reshape(-1, 4)
        matrices = np.array([t.matrix for t in transforms], dtype=np.float32).reshape(-1, 2, 3)

        def t32(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))

        return MultiViewSample(
            images=normalise_image(np.stack(crops)),  # (V, 3, S, S)
            boxes=t32(boxes),
            crop_matrix=t32(matrices),
            image_size=t32(a["image_size"]),
            gt_betas=t32(a["betas"]),
            gt_body_pose=t32(a["body_pose"]),
            gt_global_orient=t32(a["global_orient"]),
            gt_joints3d=t32(a["joints3d"]),
            gt_joints2d=t32(a["joints2d"]),
            joints_vis=t32(a["joints_vis"]),
            has_smpl=torch.tensor(True),
            has_joints3d=torch.tensor(True),
        )
