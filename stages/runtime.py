"""Where code runs and what identifies a run: below every stage (the encoders, the agent, the benchmarks)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch


def cpu_has_bf16() -> bool:
    """Does this CPU have native bf16 arithmetic (AVX512-BF16 or AMX)?

    oneDNN runs bf16 on any AVX-512 CPU, but without these units it emulates it
    and is slower than fp32; so ask the CPU, not only torch.
    """
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    native = " avx512_bf16" in flags or " amx_bf16" in flags
    return native and torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()


def resolve_device(name: str) -> torch.device:
    """`device:` of params as torch takes it: auto = CUDA where torch sees it, else the CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device = cuda, but torch sees no CUDA device (use device: auto)")
    return torch.device(name)


def fingerprint(*parts) -> str:
    """A short hash of JSON-able parts (params, network config, data digest)."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.blake2b(text.encode(), digest_size=16).hexdigest()
