"""Fixtures for the remote tests: a real sshd on loopback and a real Python 3.10 device venv.

- ``sshd`` (session): ``sshd -D -e -f <cfg>`` on 127.0.0.1 with throwaway host and user keys, its own
  known_hosts and ssh_config (``edgeflow.remote.testing.LoopbackSshd``); stopped at the end.
- ``device_venv`` (session): ``.venv-device/venv``, the device runtime made the way a Jetson has it
  (Python 3.10.13, ``edgeflow[device]`` only, no torch, no lerobot) by ``make device-env`` through the
  real ``edgeflow device setup`` path; built here when missing.
- ``echo_project``: a fresh DVC project with the test stage ``remote-echo`` and a device section
  pointing at the loopback sshd; ``run_echo`` runs the stage script there.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import yaml

from edgeflow.remote.testing import LoopbackSshd
from tests.conftest import REPO, VENV_BIN

DEVICE_ENV = REPO / ".venv-device"
HOSTILE = 'dev ice\'s $(touch PWNED) `touch PWNED2`; x|y & "z"'


@pytest.fixture(scope="session")
def device_venv() -> Path:
    venv = DEVICE_ENV / "venv"
    if not (venv / "bin" / "python").exists() or not (DEVICE_ENV / ".venv-done").exists():
        proc = subprocess.run(
            ["bash", str(REPO / "scripts/device/make_device_env.sh")],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=900,
        )
        if proc.returncode != 0:
            pytest.fail(f"make device-env failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    return venv


@pytest.fixture(scope="session")
def device_python(device_venv: Path) -> str:
    return str((DEVICE_ENV / "python").resolve())


@pytest.fixture(scope="session")
def sshd(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LoopbackSshd]:
    server = LoopbackSshd(tmp_path_factory.mktemp("sshd")).prepare()
    server.start()
    yield server
    server.stop()


def device_section(sshd: LoopbackSshd, workdir: Path, venv: Path, python: str, **extra) -> dict:
    return {
        "kind": "ssh",
        "host": sshd.alias,
        "memory_budget_mb": 8192,
        "ssh_config": str(sshd.ssh_config),
        "workdir": str(workdir),
        "venv": str(venv),
        "python": python,
        "retries": 4,
        "backoff_s": 0.3,
        "backoff_max_s": 2.0,
        "connect_timeout_s": 5,
        "keepalive_s": 2,
        **extra,
    }


class EchoProject:
    """A DVC project in tmp with the remote-echo stage; ``run()`` runs its script like DVC would."""

    def __init__(self, root: Path, device: dict, input_bytes: bytes) -> None:
        self.root = root
        self.device = device
        root.mkdir(parents=True)
        (root / "stages").mkdir()
        shutil.copy2(Path(__file__).with_name("echo_stage.py"), root / "stages" / "remote_echo.py")
        self.input = root / "artifacts" / "echo-in" / "data.bin"
        self.input.parent.mkdir(parents=True)
        self.input.write_bytes(input_bytes)
        (root / "dvc.yaml").write_text(
            yaml.safe_dump(
                {
                    "stages": {
                        "remote-echo": {
                            "cmd": "python stages/remote_echo.py",
                            "deps": ["stages/remote_echo.py", "artifacts/echo-in/data.bin"],
                            "params": ["base", "paths", "device", "remote_echo"],
                            "outs": ["artifacts/remote-echo"],
                        }
                    }
                },
                sort_keys=False,
            )
        )
        (root / ".gitignore").write_text("/artifacts/remote-echo\n")
        self.write_params()
        subprocess.run(
            [str(VENV_BIN / "dvc"), "init", "-q", "--no-scm"], cwd=root, check=True, capture_output=True
        )

    def write_params(self, **echo) -> None:
        params = {
            "base": {"profile": "smoke", "seed": 0, "experiment": "remote-tests"},
            "paths": {"artifacts": "artifacts"},
            "device": self.device,
            "remote_echo": echo,
        }
        (self.root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))

    @property
    def out(self) -> Path:
        return self.root / "artifacts" / "remote-echo"

    def leftovers(self) -> list[str]:
        """Anything in artifacts/ besides the input and a complete out (temporary folders included)."""
        names = sorted(p.name for p in (self.root / "artifacts").iterdir())
        return [n for n in names if n not in ("echo-in", "remote-echo")]

    def run(
        self,
        *,
        env: dict | None = None,
        timeout: float = 180,
        args: list[str] | None = None,
        popen: bool = False,
    ):
        full_env = {
            **os.environ,
            "PATH": f"{VENV_BIN}:{os.environ.get('PATH', '')}",
            "EDGEFLOW_TRACKING": "0",
            **(env or {}),
        }
        argv = args or [sys.executable, "stages/remote_echo.py"]
        if popen:
            return subprocess.Popen(
                argv, cwd=self.root, env=full_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
            )
        return subprocess.run(
            argv, cwd=self.root, env=full_env, capture_output=True, text=True, timeout=timeout
        )


@pytest.fixture
def make_echo_project(
    tmp_path: Path, sshd: LoopbackSshd, device_venv: Path, device_python: str
) -> Callable[..., EchoProject]:
    def make(
        input_bytes: bytes = b"hello device\n" * 1000,
        workdir: Path | None = None,
        name: str = "proj",
        **device_extra,
    ) -> EchoProject:
        wd = workdir or (tmp_path / "device-work")
        device = device_section(sshd, wd, device_venv, device_python, **device_extra)
        return EchoProject(tmp_path / name, device, input_bytes)

    return make
