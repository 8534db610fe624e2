"""Re-extract BlazePose's two model files and MediaPipe's licence from the mediapipe wheel.

The files in `model/keypoints/assets/` came out of `mediapipe==0.10.21` (the last wheels that
ship the legacy pose models; 0.10.30+ ship none). The run time never imports mediapipe: this
script only unzips. Usage::

    pip download --no-deps mediapipe==0.10.21 -d /tmp/mp
    python -m model.keypoints.extract_assets /tmp/mp/mediapipe-0.10.21-*.whl

It checks each file's sha256 against `PROVENANCE` and refuses to write a file that differs.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import zipfile
from pathlib import Path

ASSETS = Path(__file__).resolve().parent / "assets"
# wheel member -> file name in assets/
MEMBERS = {
    "mediapipe/modules/pose_detection/pose_detection.tflite": "pose_detection.tflite",
    "mediapipe/modules/pose_landmark/pose_landmark_full.tflite": "pose_landmark_full.tflite",
    "mediapipe-0.10.21.dist-info/LICENSE": "LICENSE",
}
# sha256 of each file as committed (also written in assets/PROVENANCE)
SHA256 = {
    "pose_detection.tflite": "9ba9dd3d42efaaba86b4ff0122b06f29c4122e756b329d89dca1e297fd8f866c",
    "pose_landmark_full.tflite": "e9a5c5cb17f736fafd4c2ec1da3b3d331d6edbe8a0d32395855aeb2cdfd64b9f",
    "LICENSE": "8707eef0533987efc5b155d64761eeb6e20793f50b9bd1a68dad1cf4719d0ed8",
}

log = logging.getLogger(__name__)


def extract(wheel: Path, out: Path = ASSETS) -> dict[str, str]:
    """Copy the members out of `wheel` into `out` after checking their sha256.

    Args:
        wheel: path to `mediapipe-0.10.21-*.whl`.
        out: destination folder.

    Returns:
        file name -> sha256 of what was written.

    Raises:
        ValueError: a member is missing from the wheel or its hash is not the recorded one.
    """
    out.mkdir(parents=True, exist_ok=True)
    written = {}
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        for member, name in MEMBERS.items():
            if member not in names:
                raise ValueError(f"{wheel} has no {member}: is it mediapipe 0.10.21?")
            data = zf.read(member)
            digest = hashlib.sha256(data).hexdigest()
            if digest != SHA256[name]:
                raise ValueError(f"{member}: sha256 {digest}, expected {SHA256[name]}")
            (out / name).write_bytes(data)
            written[name] = digest
            log.info("%s: %d bytes, sha256 %s", name, len(data), digest)
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("wheel", type=Path, help="mediapipe-0.10.21-*.whl")
    parser.add_argument("--out", type=Path, default=ASSETS)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    extract(args.wheel, args.out)


if __name__ == "__main__":
    main()
