"""One line naming the machine a benchmark or study ran on (CPU model, cores, GPU, versions)."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_name() -> str:
    """The CPU model from /proc/cpuinfo, or what `platform` knows elsewhere."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def describe(threads: int | None = None) -> str:
    """e.g. 'Intel Xeon ..., 2 cores (1 torch thread), no GPU, torch 2.14.1, Python 3.11.7'."""
    import torch

    gpu = torch.cuda.get_device_name() if torch.cuda.is_available() else "no GPU"
    cores = f"{os.cpu_count()} cores" + (f" ({threads} torch thread(s))" if threads else "")
    return f"{cpu_name()}, {cores}, {gpu}, torch {torch.__version__}, Python {platform.python_version()}"
