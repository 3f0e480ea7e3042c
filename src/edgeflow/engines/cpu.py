"""What this CPU's matrix units are, and which engine backend a build gets by default.

``build_engine.backend=auto`` (the default) picks by the machine the engine is built and run on
(device side): OpenVINO where the CPU has integer or bfloat16 matrix instructions it compiles for —
x86 AMX (``amx_int8``, ``amx_bf16``) or VNNI (``avx512_vnni``, ``avx_vnni``) — and ONNX Runtime, the
portable fallback, everywhere else. The choice and the flags behind it are written into
``engine.json`` (``backend_selection``) and shown in the report. ``backend=onnxruntime|openvino|tensorrt``
still forces one.

Which precision runs natively where (x86, OpenVINO's CPU plugin):

- ``bf16``: AMX-BF16 tiles (``amx_bf16``) or AVX512-BF16 (``avx512_bf16``);
- ``fp16``: AVX512-FP16 (``avx512_fp16``, Sapphire Rapids and later) or AMX-FP16 (``amx_fp16``,
  Granite Rapids) — on a CPU without them OpenVINO would quietly compute in FP32, so a build refuses;
- ``int8``: AMX-INT8 tiles (``amx_int8``), else VNNI dot products (``avx512_vnni`` / ``avx_vnni``).

Reads ``/proc/cpuinfo`` only (Linux); device-safe (no optional package).
"""

from __future__ import annotations

import os
import platform
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

# CPU flags (Linux /proc/cpuinfo spelling) that name a matrix or dot-product unit, x86 and ARM64.
MATRIX_FLAGS: tuple[str, ...] = (
    "amx_tile",
    "amx_int8",
    "amx_bf16",
    "amx_fp16",
    "avx512_vnni",
    "avx_vnni",
    "avx512_bf16",
    "avx512_fp16",
    "avx512f",
    "avx2",
    # ARM64 (Features line): int8 dot product, int8 matrix multiply, bf16.
    "asimddp",
    "i8mm",
    "bf16",
    "sve",
)
# Flags that make OpenVINO the default backend (the rule: AMX or VNNI).
OPENVINO_DEFAULT_FLAGS: tuple[str, ...] = ("amx_int8", "amx_bf16", "avx512_vnni", "avx_vnni")
# Native support per precision (any one flag suffices), for OpenVINO's CPU plugin on x86.
NATIVE_PRECISION_FLAGS: dict[str, tuple[str, ...]] = {
    "fp32": (),
    "bf16": ("amx_bf16", "avx512_bf16"),
    "fp16": ("avx512_fp16", "amx_fp16"),
    "int8": ("amx_int8", "avx512_vnni", "avx_vnni"),
}


@dataclass(frozen=True)
class CpuInfo:
    """The facts about this CPU a backend choice depends on."""

    # platform.machine(): x86_64, aarch64, …
    machine: str
    # CPU model name from /proc/cpuinfo ("" when unknown).
    model: str
    # The MATRIX_FLAGS this CPU has, sorted.
    flags: tuple[str, ...]

    def has_any(self, names: tuple[str, ...]) -> bool:
        return any(f in self.flags for f in names)

    def native(self, precision: str) -> bool:
        """Whether ``precision`` has native matrix instructions here (fp32 always)."""
        return self.has_any(NATIVE_PRECISION_FLAGS[precision]) or not NATIVE_PRECISION_FLAGS[precision]

    def as_dict(self) -> dict[str, Any]:
        return {"machine": self.machine, "model": self.model, "flags": list(self.flags)}


def parse_cpuinfo(text: str, machine: str) -> CpuInfo:
    """A :class:`CpuInfo` from the text of ``/proc/cpuinfo`` (first processor's entries)."""
    flags: set[str] = set()
    model = ""
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip().lower()
        if key in ("flags", "features") and not flags:
            flags = set(value.split())
        elif key in ("model name", "cpu model", "hardware") and not model:
            model = value.strip()
    return CpuInfo(machine=machine, model=model, flags=tuple(sorted(f for f in flags if f in MATRIX_FLAGS)))


@lru_cache(maxsize=1)
def cpu_info() -> CpuInfo:
    """This machine's :class:`CpuInfo` (empty flags where /proc/cpuinfo is unreadable)."""
    path = Path("/proc/cpuinfo")
    text = path.read_text() if path.is_file() and os.access(path, os.R_OK) else ""
    return parse_cpuinfo(text, platform.machine())


def default_backend(info: CpuInfo | None = None) -> tuple[str, str]:
    """``(backend, reason)``: openvino where the CPU has AMX or VNNI, onnxruntime otherwise."""
    info = info or cpu_info()
    units = [f for f in OPENVINO_DEFAULT_FLAGS if f in info.flags]
    if units:
        return "openvino", f"CPU has {', '.join(units)} (AMX/VNNI): OpenVINO uses them"
    return "onnxruntime", (
        f"CPU ({info.machine}) has no AMX or VNNI ({', '.join(OPENVINO_DEFAULT_FLAGS)}): "
        "ONNX Runtime, the portable backend"
    )


def resolve_backend(requested: str, info: CpuInfo | None = None) -> dict[str, Any]:
    """What ``build_engine.backend`` resolves to here: ``{"requested", "backend", "reason", "cpu"}``."""
    info = info or cpu_info()
    if requested == "auto":
        backend, reason = default_backend(info)
    else:
        backend, reason = requested, f"forced by build_engine.backend={requested}"
    return {"requested": requested, "backend": backend, "reason": reason, "cpu": info.as_dict()}
