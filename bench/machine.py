"""The CPU name the benchmarks print beside their results (lscpu's "Model name")."""

import platform
import subprocess


def cpu_name() -> str:
    """lscpu's model name; `platform.processor()` (or "unknown CPU") where lscpu fails."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        out = ""
    for line in out.splitlines():
        if line.startswith("Model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown CPU"
