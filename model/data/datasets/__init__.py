"""Human3.6M, MPI-INF-3DHP and TotalCapture in the official multi-view record format.

One dataset class (`MultiViewRecordDataset`) reads all three; each module only holds a
`DatasetSpec` (file names, grouping keys, camera map, subsampling). See docs/data.md.
"""

import argparse
from dataclasses import replace

from model.config import RealDataConfig
from model.data.datasets import h36m, mpii3d, totalcapture
from model.data.datasets.common import SPLITS, DatasetSpec, MultiViewRecordDataset, group_views
from model.data.datasets.records import DatasetError, ImageReader, load_records

SPECS: dict[str, DatasetSpec] = {s.name: s for s in (h36m.SPEC, mpii3d.SPEC, totalcapture.SPEC)}

__all__ = [
    "SPECS", "DatasetError", "DatasetSpec", "ImageReader", "MultiViewRecordDataset",
    "add_dataset_arguments", "build_dataset", "config_from_args", "group_views", "load_records",
    "parse_dataset",
]


def build_dataset(config: RealDataConfig) -> MultiViewRecordDataset:
    """The dataset that `config.name` names, read from `config.root`."""
    spec = SPECS.get(config.name)
    if spec is None:
        raise DatasetError(f"unknown dataset {config.name!r}; choose one of {sorted(SPECS)}")
    return MultiViewRecordDataset(spec, config)


def parse_dataset(text: str, base: RealDataConfig | None = None) -> RealDataConfig | None:
    """``"h36m:/data/mocap"`` -> a config with that name and root; None for other strings.

    Lets a data-path setting name either a synthetic shard folder or a real dataset.
    """
    name, sep, root = text.partition(":")
    if not sep or name not in SPECS:
        return None
    return replace(base or RealDataConfig(), name=name, root=root or ".")


def add_dataset_arguments(parser: argparse.ArgumentParser) -> None:
    """``--dataset``, ``--data-root``, ``--split``, ``--views``, ... for a subcommand."""
    d = RealDataConfig()
    g = parser.add_argument_group("real datasets (official record format)")
    g.add_argument("--dataset", choices=sorted(SPECS), default=d.name, help="which dataset")
    g.add_argument("--data-root", default=d.root,
                   help="folder holding <source>/annot/*.pkl and <source>/images[.zip]")
    g.add_argument("--split", choices=SPLITS, default=d.split, help="official split")
    g.add_argument("--views", type=lambda s: tuple(int(v) for v in s.split(",")),
                   default=d.views, help="comma-separated view slots, e.g. 0,2")
    g.add_argument("--crop-size", type=int, default=d.crop_size, help="crop side, pixels")
    g.add_argument("--image-format", choices=("auto", "zip", "folder"), default=d.image_format)
    g.add_argument("--with-damaged", action="store_true",
                   help="Human3.6M: keep the damaged S9 sequences")
    g.add_argument("--every", type=int, default=d.every,
                   help="keep every n-th view group (0 = the official rate)")


def config_from_args(args: argparse.Namespace) -> RealDataConfig:
    """The `RealDataConfig` of arguments added by `add_dataset_arguments`."""
    return RealDataConfig(
        name=args.dataset, root=args.data_root, split=args.split, views=tuple(args.views),
        crop_size=args.crop_size, image_format=args.image_format,
        with_damaged=args.with_damaged, every=args.every,
    )
