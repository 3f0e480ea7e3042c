"""A throwaway OpenSSH server on loopback: the "device" of edgeflow's tests and benchmarks.

It runs the system ``sshd`` as the current user on an unprivileged 127.0.0.1 port with its own host
key, a throwaway user key, its own ``known_hosts`` and an ``ssh_config`` naming the device by a host
alias — so the code under test goes through exactly the path a user's ``~/.ssh/config`` takes. Key
authentication only; host keys are checked (``StrictHostKeyChecking yes`` in the generated config).
Host side only (tests, benchmarks); never imported by the pipeline.
"""

from __future__ import annotations

import contextlib
import getpass
import logging
import os
import shlex
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

log = logging.getLogger(__name__)

SSHD = "/usr/sbin/sshd"
ALIAS = "edgeflow-test-device"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def keygen(path: Path) -> None:
    subprocess.run(
        ["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-C", "edgeflow-test", "-f", str(path)],
        check=True,
        capture_output=True,
    )


class LoopbackSshd:
    """``sshd -D -e -f <cfg>`` on 127.0.0.1; :meth:`cut` drops its connections, :meth:`kill` the daemon."""

    def __init__(self, root: Path, port: int | None = None, alias: str = ALIAS) -> None:
        self.root = Path(root)
        self.port = port or free_port()
        self.alias = alias
        self.proc: subprocess.Popen | None = None
        self.host_key = self.root / "ssh_host_ed25519_key"
        self.user_key = self.root / "id_ed25519"
        self.known_hosts = self.root / "known_hosts"
        self.ssh_config = self.root / "ssh_config"
        self.sshd_config = self.root / "sshd_config"
        self.log_file = self.root / "sshd.log"

    def prepare(self) -> LoopbackSshd:
        if not Path(SSHD).exists():
            raise RuntimeError(f"{SSHD} not found: apt-get install openssh-server (scripts/setup.sh does)")
        self.root.mkdir(parents=True, exist_ok=True)
        os.chmod(self.root, 0o700)
        if not self.host_key.exists():
            keygen(self.host_key)
        if not self.user_key.exists():
            keygen(self.user_key)
        (self.root / "authorized_keys").write_text(self.user_key.with_suffix(".pub").read_text())
        os.chmod(self.root / "authorized_keys", 0o600)
        self.trust_host_key(self.host_key)
        if os.geteuid() == 0:
            Path("/run/sshd").mkdir(mode=0o755, exist_ok=True)  # sshd's privilege-separation directory
        self.sshd_config.write_text(
            f"Port {self.port}\nListenAddress 127.0.0.1\nHostKey {self.host_key}\n"
            f"PidFile {self.root / 'sshd.pid'}\nAuthorizedKeysFile {self.root / 'authorized_keys'}\n"
            # The test sshd runs as the current user (root here): root may log in, by key only.
            "PermitRootLogin prohibit-password\nPubkeyAuthentication yes\nPasswordAuthentication no\n"
            # StrictModes no: the keys live under /tmp (world-writable, sticky), which StrictModes rejects.
            "KbdInteractiveAuthentication no\nUsePAM no\nStrictModes no\nMaxStartups 64:30:128\n"
            "MaxSessions 64\nClientAliveInterval 5\nPrintMotd no\nLogLevel INFO\nSubsystem sftp internal-sftp\n"
        )
        self.ssh_config.write_text(
            f"Host {self.alias}\n  HostName 127.0.0.1\n  Port {self.port}\n  User {getpass.getuser()}\n"
            f"  IdentityFile {self.user_key}\n  IdentitiesOnly yes\n  UserKnownHostsFile {self.known_hosts}\n"
            f"  GlobalKnownHostsFile {self.root / 'global_known_hosts'}\n  StrictHostKeyChecking yes\n"
            "  ControlMaster no\n  LogLevel ERROR\n"
        )
        return self

    def trust_host_key(self, key: Path) -> None:
        """Write known_hosts so that it trusts ``key`` (public half read from ``key``.pub) for this port."""
        pub = key.with_suffix(".pub").read_text().split()
        self.known_hosts.write_text(f"[127.0.0.1]:{self.port} {pub[0]} {pub[1]}\n")

    def start(self, timeout_s: float = 10.0) -> LoopbackSshd:
        if not self.sshd_config.exists():
            self.prepare()
        log_f = open(self.log_file, "ab")  # noqa: SIM115 - kept open for the daemon's lifetime
        self.proc = subprocess.Popen(
            [SSHD, "-D", "-e", "-f", str(self.sshd_config)],
            stdout=log_f,
            stderr=log_f,
            stdin=subprocess.DEVNULL,
        )
        log_f.close()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"sshd exited ({self.proc.returncode}): {self.log_file.read_text()[-2000:]}"
                )
            with (
                contextlib.suppress(OSError),
                socket.create_connection(("127.0.0.1", self.port), timeout=0.5) as s,
            ):
                if s.recv(4).startswith(b"SSH-"):
                    return self
            time.sleep(0.05)
        raise RuntimeError(f"sshd did not listen on 127.0.0.1:{self.port} within {timeout_s} s")

    def session_pids(self) -> list[int]:
        """Processes serving connections now (descendants of the daemon)."""
        if self.proc is None:
            return []
        import psutil

        try:
            return [c.pid for c in psutil.Process(self.proc.pid).children(recursive=True)]
        except psutil.NoSuchProcess:
            return []

    def cut(self) -> int:
        """Drop every open connection mid-flight (SIGKILL to the sessions); the daemon keeps listening."""
        pids = self.session_pids()
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        return len(pids)

    def kill(self) -> None:
        """SIGKILL the daemon and its sessions (``start`` brings it back on the same port and key)."""
        self.cut()
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.proc = None

    def stop(self) -> None:
        self.cut()
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None

    def ssh(self, *remote: str) -> subprocess.CompletedProcess:
        """Run a command through this server the way a user would (``ssh -F ssh_config alias …``)."""
        command = " ".join(shlex.quote(w) for w in remote)
        argv = [
            shutil.which("ssh") or "ssh",
            "-F",
            str(self.ssh_config),
            "-o",
            "BatchMode=yes",
            "--",
            self.alias,
        ]
        return subprocess.run([*argv, command], capture_output=True, text=True, timeout=60)

    def __enter__(self) -> LoopbackSshd:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def make_device_venv(dest: Path, python: str, wheelhouse: Path, workdir: Path | None = None) -> dict:
    """Build the loopback device's venv at ``dest`` with the real ``edgeflow device setup`` path
    (sshd on loopback, wheel built and copied, venv from ``python``, offline install from
    ``wheelhouse``); returns what it measured (seconds, install size)."""
    import json
    import tempfile

    from edgeflow.core.sections import DeviceConfig
    from edgeflow.remote.provision import setup_device

    dest = Path(dest).resolve()
    with (
        tempfile.TemporaryDirectory(prefix="edgeflow-sshd-") as tmp,
        LoopbackSshd(Path(tmp) / "sshd") as sshd,
    ):
        device = DeviceConfig(
            kind="ssh",
            host=sshd.alias,
            ssh_config=str(sshd.ssh_config),
            workdir=str(workdir or Path(tmp) / "device"),
            python=python,
            venv=str(dest),
            retries=1,
        )
        started = time.monotonic()
        info = setup_device(device, wheelhouse=wheelhouse)
        took = time.monotonic() - started
    size = sum(p.stat().st_size for p in dest.rglob("*") if p.is_file() and not p.is_symlink())
    report = {
        "setup_s": round(took, 1),
        "venv_bytes": size,
        "venv_mb": round(size / 1e6, 1),
        "python": info["python"],
        "edgeflow": info.get("edgeflow"),
        "torch_importable": info["torch_importable"],
        "lerobot_importable": info["lerobot_importable"],
        "packages": {k: v for k, v in info["packages"].items() if v},
    }
    (dest / "edgeflow-device-env.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


def _main() -> None:
    import argparse
    import json

    from edgeflow.core.entry import run_main

    p = argparse.ArgumentParser(
        prog="python -m edgeflow.remote.testing",
        description="make the loopback device's venv through a throwaway sshd",
    )
    p.add_argument("dest", type=Path)
    p.add_argument("--python", required=True, help="the device's Python (3.10)")
    p.add_argument("--wheelhouse", required=True, type=Path)
    p.add_argument("--workdir", type=Path, help="device work folder to keep (its store caches the wheels)")
    args = p.parse_args()
    run_main(
        lambda: print(
            json.dumps(make_device_venv(args.dest, args.python, args.wheelhouse, args.workdir), indent=2)
        )
    )


if __name__ == "__main__":
    _main()
