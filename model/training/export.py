"""Re-save a checkpoint for shipping, e.g. with float16 parameters (half the size).

    python -m model.training.export runs/demo/best.safetensors \\
        model/assets/uhmr_demo.safetensors --float16 --notes "..."

The config and metadata are kept (notes are replaced when given); BatchNorm statistics and
mean parameters stay float32 (`model.networks.checkpoint`).
"""

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

logger = logging.getLogger(__name__)


def export_checkpoint(src: str | Path, dst: str | Path, float16: bool = False,
                      notes: str | None = None) -> None:
    """Load `src` and write it to `dst` (float16 parameters when asked)."""
    from model.networks.checkpoint import load_checkpoint, save_checkpoint

    model, metadata = load_checkpoint(src)
    if notes is not None:
        metadata = dataclasses.replace(metadata, notes=notes)
    Path(dst).parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(dst, model, metadata, weights_dtype="float16" if float16 else "float32")
    logger.info("wrote %s (%.1f MB)", dst, Path(dst).stat().st_size / 1e6)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("src", type=Path)
    parser.add_argument("dst", type=Path)
    parser.add_argument("--float16", action="store_true", help="store parameters as float16")
    parser.add_argument("--notes", default=None, help="replace the metadata notes")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    export_checkpoint(args.src, args.dst, args.float16, args.notes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
