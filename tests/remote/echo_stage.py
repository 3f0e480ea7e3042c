"""A small device-safe stage for the remote tests (copied into each test project as
``stages/remote_echo.py``): reads ``artifacts/echo-in/data.bin`` and writes ``artifacts/remote-echo/``
through the ordinary stage frame (atomic folder, manifest with sha256, metrics.json).

Knobs in its ``remote_echo`` params section let a test make it slow (cut the connection while it
runs), big (cut it while outputs come back), crash, or corrupt its own output after the manifest is
written (what a bad disk on the device would do).
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import platform
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from edgeflow.core.artifacts import write_json
from edgeflow.core.config import require_positive
from edgeflow.core.sections import BaseConfig, DeviceConfig, PathsConfig
from edgeflow.stage import StageContext, run_stage, stage_main

INPUT = "artifacts/echo-in/data.bin"


@dataclass(frozen=True)
class EchoConfig:
    # Size of the generated payload output, in MB (deterministic bytes from base.seed).
    payload_mb: float = 0.1
    # Seconds to sleep in the middle of the stage.
    sleep_s: float = 0.0
    # When set, the stage raises RuntimeError with this message.
    crash: str = ""
    # Flip a byte of copy.bin after the output folder (and its manifest) is in place.
    corrupt: bool = False

    def __post_init__(self) -> None:
        require_positive(payload_mb=self.payload_mb)


@dataclass(frozen=True)
class EchoStageConfig:
    base: BaseConfig
    paths: PathsConfig
    device: DeviceConfig
    remote_echo: EchoConfig


def _body(cfg: EchoStageConfig, ctx: StageContext) -> None:
    started = time.time()
    data = Path(INPUT).read_bytes()
    (ctx.out_dir / "copy.bin").write_bytes(data)
    rng = random.Random(cfg.base.seed)
    n = int(cfg.remote_echo.payload_mb * 1e6)
    (ctx.out_dir / "payload.bin").write_bytes(rng.getrandbits(8 * n).to_bytes(n, "little") if n else b"")
    print(f"remote-echo: read {len(data)} bytes, python {platform.python_version()}", flush=True)
    if cfg.remote_echo.sleep_s:
        time.sleep(cfg.remote_echo.sleep_s)
    if cfg.remote_echo.crash:
        raise RuntimeError(cfg.remote_echo.crash)
    write_json(
        ctx.out_dir / "env.json",
        {
            "python": platform.python_version(),
            "executable": sys.executable,
            "on_device": os.environ.get("EDGEFLOW_ON_DEVICE", ""),
            "tracking": os.environ.get("EDGEFLOW_TRACKING", ""),
            "torch_importable": importlib.util.find_spec("torch") is not None,
            "lerobot_importable": importlib.util.find_spec("lerobot") is not None,
            "cwd": os.getcwd(),
            # Wall-clock span of the body (the pool tests check that no two runs on a device overlap).
            "started": started,
            "ended": time.time(),
        },
    )
    ctx.tracker.log_metrics(
        {
            "remote_echo": {
                "input_bytes": len(data),
                "payload_bytes": n,
                "input_sha_prefix": int(hashlib.sha256(data).hexdigest()[:8], 16),
            }
        }
    )


def remote_echo_stage(cfg: EchoStageConfig, args: object) -> None:
    out = run_stage(
        "remote-echo",
        cfg,
        _body,
        out_dir=cfg.paths.stage_dir("remote-echo"),
        inputs={"data": INPUT},
        experiment=cfg.base.experiment,
    )
    if cfg.remote_echo.corrupt:
        with open(out / "copy.bin", "r+b") as f:
            first = f.read(1)
            f.seek(0)
            f.write(bytes([first[0] ^ 0xFF]) if first else b"X")


if __name__ == "__main__":
    stage_main("remote-echo", EchoStageConfig, remote_echo_stage, device_bound=True)
