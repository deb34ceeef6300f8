"""What ran the check: Python, torch, CUDA, the GPU, threads, float32 precision settings,
and whether open3d or rerun got imported (the GPU path must import neither)."""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
import sys
from typing import Any

import torch


def environment(device: torch.device) -> dict[str, Any]:
    """What ran it: Python, torch, CUDA, the GPU, threads, float32 precision settings."""
    env: dict[str, Any] = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cuda_available": torch.cuda.is_available(),
        "torch_cuda": torch.version.cuda,
        "cudnn": torch.backends.cudnn.version() if torch.backends.cudnn.is_available() else None,
        "matmul_allow_tf32": torch.backends.cuda.matmul.allow_tf32,
        "cudnn_allow_tf32": torch.backends.cudnn.allow_tf32,
        "float32_matmul_precision": torch.get_float32_matmul_precision(),
        "device": str(device),
    }
    if device.type == "cuda":
        p = torch.cuda.get_device_properties(device)
        env.update(
            gpu=p.name,
            gpu_memory_gib=p.total_memory / 2**30,
            gpu_capability=f"{p.major}.{p.minor}",
            gpu_sms=p.multi_processor_count,
        )
    if shutil.which("nvidia-smi"):
        try:
            q = "--query-gpu=name,driver_version,memory.total,clocks.max.sm"
            env["nvidia_smi"] = subprocess.run(
                ["nvidia-smi", q, "--format=csv,noheader"],
                capture_output=True,
                text=True,
                timeout=20,
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            pass
    return env


def heavy_modules() -> dict[str, bool]:
    """Whether open3d or rerun got imported (the GPU path must import neither)."""
    return {m: m in sys.modules and sys.modules[m] is not None for m in ("open3d", "rerun")}
