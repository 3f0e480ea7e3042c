"""The host's SSH client: the system OpenSSH ``ssh``, its errors sorted into transient and not, and
retries with backoff.

Every remote command is one string built with :func:`shlex.quote` from an argv list, so no path or
name ever reaches the remote shell unquoted. Options always passed: ``BatchMode=yes`` (never a
password prompt), ``StrictHostKeyChecking=yes|accept-new`` (never ``no``), public-key auth only.
Everything else (user, port, key, ProxyJump) comes from the user's ssh config for the host alias.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shlex
import shutil
import stat
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, TypeVar

from edgeflow.core.errors import EdgeflowError
from edgeflow.core.sections import DeviceConfig

log = logging.getLogger(__name__)
T = TypeVar("T")

AGENT_SOURCE = (Path(__file__).with_name("agent.py")).read_text(encoding="utf-8")


class DeviceError(EdgeflowError):
    """The device cannot be used as configured (host key, auth, disk, missing venv …)."""


class HostKeyError(DeviceError):
    """ssh refused the device's host key (changed or unknown)."""


class DeviceUnreachable(DeviceError):
    """The connection kept failing after every retry."""


class RemoteStageError(EdgeflowError):
    """The stage itself failed on the device."""


class TransientSshError(Exception):
    """A dropped or refused connection: worth a retry (internal; never reaches the user as is)."""


# ssh exits 255 for its own errors. These stderr fragments mean retrying cannot help.
_FATAL = (
    ("REMOTE HOST IDENTIFICATION HAS CHANGED", "host_key_changed"),
    ("Host key verification failed", "host_key_unknown"),
    ("No ED25519 host key is known", "host_key_unknown"),
    ("host key is known for", "host_key_unknown"),
    # "user@host: Permission denied (publickey)." — not the master's "refused session request:
    # Permission denied", which only means the shared connection is going down (transient).
    ("Permission denied (", "auth"),
    ("Too many authentication failures", "auth"),
    ("Could not resolve hostname", "resolve"),
    ("Bad configuration option", "config"),
    ("bad configuration option", "config"),
    ("Can't open user config file", "config"),
    ("no argument after keyword", "config"),
)


def _fatal_message(kind: str, host: str, stderr: str) -> DeviceError:
    last = next((ln.strip() for ln in reversed(stderr.splitlines()) if ln.strip()), "")
    if kind == "host_key_changed":
        return HostKeyError(
            f"the host key of device '{host}' has CHANGED and ssh refused to connect (possible man-in-the-middle); "
            f"if the device was reinstalled, check its new fingerprint, then remove the old key with "
            f"`ssh-keygen -R <its host name>` and connect once with `ssh {host}`"
        )
    if kind == "host_key_unknown":
        return HostKeyError(
            f"device '{host}' has no trusted host key in known_hosts: connect once with `ssh {host}` and check the "
            f"fingerprint (or set device.host_key_checking=accept-new to trust it on first use); ssh said: {last}"
        )
    if kind == "auth":
        return DeviceError(
            f"key authentication to device '{host}' failed: add your public key with "
            f"`ssh-copy-id {host}` and check IdentityFile in ~/.ssh/config; ssh said: {last}"
        )
    if kind == "resolve":
        return DeviceError(
            f"'{host}' is not a known host alias or name: add a `Host {host}` entry to ~/.ssh/config "
            f"(HostName, User, Port, IdentityFile); ssh said: {last}"
        )
    return DeviceError(f"ssh configuration for device '{host}' is invalid: {last}")


def classify_ssh_failure(host: str, stderr: str) -> Exception:
    """The exception for an ssh exit status 255: a fatal DeviceError or a TransientSshError."""
    for needle, kind in _FATAL:
        if needle in stderr:
            return _fatal_message(kind, host, stderr)
    last = next((ln.strip() for ln in reversed(stderr.splitlines()) if ln.strip()), "connection lost")
    return TransientSshError(last)


class SshClient:
    """Runs commands on the device named by ``DeviceConfig.host`` through the system ``ssh``."""

    def __init__(self, device: DeviceConfig) -> None:
        if not device.is_remote:
            raise ValueError("SshClient needs device.kind=ssh")
        self.device = device
        self.ssh = shutil.which("ssh")
        if not self.ssh:
            raise DeviceError("the OpenSSH client (`ssh`) is not installed: apt-get install openssh-client")
        if device.ssh_config:
            from edgeflow.remote.ssh_config import check_ssh_config_file

            try:
                check_ssh_config_file(device.ssh_config)
            except ValueError as exc:
                raise DeviceError(f"device.{exc}") from None
        self.retries_used = 0
        self._master_checked = False
        self._control_path: str | None = None

    def base_argv(self) -> list[str]:
        """``ssh`` and its options, up to and including the destination."""
        d = self.device
        argv = [self.ssh]
        if d.ssh_config:
            argv += ["-F", str(Path(d.ssh_config).expanduser())]
        # First value wins in ssh: the safety options come before anything the user adds.
        argv += [
            "-o",
            "BatchMode=yes",
            "-o",
            f"StrictHostKeyChecking={d.host_key_checking}",
            "-o",
            "PasswordAuthentication=no",
            "-o",
            "KbdInteractiveAuthentication=no",
        ]
        for opt in d.ssh_options:
            argv += ["-o", opt]
        argv += [
            "-o",
            f"ConnectTimeout={d.connect_timeout_s}",
            "-o",
            f"ServerAliveInterval={d.keepalive_s}",
            "-o",
            "ServerAliveCountMax=3",
        ]
        if self.control_path:
            # Reuse the master connection when it is up; without it ssh connects directly.
            argv += ["-o", "ControlMaster=no", "-o", f"ControlPath={self.control_path}"]
        return [*argv, "-T", "--", d.host]

    @property
    def control_path(self) -> str | None:
        """The master connection's socket (``device.multiplex``), in a private per-user folder:
        ``$XDG_RUNTIME_DIR/edgeflow-ssh`` when the user has one, else ``<tmp>/edgeflow-ssh-<uid>``.
        A folder there that is not a real folder of this user with mode 0700 is refused (another
        user could otherwise plant or read the socket)."""
        if not self.device.multiplex:
            return None
        if self._control_path is None:
            self._control_path = str(private_socket_dir() / "%C")
        return self._control_path

    def ensure_master(self) -> None:
        """Start the shared master connection if it is not running (``device.multiplex``).

        Started on its own with its stdio on /dev/null (``ssh -M -N -f``), so no command's pipes are
        held open by it; it exits ``ControlPersist`` seconds after its last use. If it cannot start,
        commands simply connect directly and report their own error.
        """
        if not self.control_path or self._master_checked:
            return
        check = [*self.base_argv()[:-3], "-O", "check", "--", self.device.host]
        if subprocess.run(check, stdin=subprocess.DEVNULL, capture_output=True).returncode == 0:
            self._master_checked = True
            return
        start = [
            *self.base_argv()[:-3],
            "-o",
            "ControlMaster=yes",
            "-o",
            "ControlPersist=60",
            "-M",
            "-N",
            "-f",
            "--",
            self.device.host,
        ]
        # Options given first win: drop the ControlMaster=no of base_argv for this one.
        i = start.index("ControlMaster=no")
        del start[i - 1 : i + 1]
        subprocess.run(
            start,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            timeout=self.device.connect_timeout_s * 3,
        )
        self._master_checked = True

    def command(self, remote_argv: list[str]) -> list[str]:
        """The full local argv running ``remote_argv`` on the device, each word shell-quoted (a
        leading ``~/`` stays unquoted so the remote shell expands it to the login's home)."""
        return [*self.base_argv(), " ".join(remote_word(str(a)) for a in remote_argv)]

    def agent_argv(self, python: str, command: str) -> list[str]:
        """Remote argv running the device agent (``edgeflow.remote.agent``) with ``python``."""
        return [python, "-c", AGENT_SOURCE, command]

    def popen(self, remote_argv: list[str], **kw) -> subprocess.Popen:
        """Start ``remote_argv`` on the device; stdin/stdout are pipes, stderr is captured."""
        return subprocess.Popen(
            self.command(remote_argv),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            **kw,
        )

    def run(
        self, remote_argv: list[str], input: bytes = b"", timeout: float | None = None
    ) -> subprocess.CompletedProcess:
        """Run ``remote_argv`` to completion; raises the classified error when ssh itself fails (255)."""
        proc = subprocess.run(self.command(remote_argv), input=input, capture_output=True, timeout=timeout)
        if proc.returncode == 255:
            raise classify_ssh_failure(self.device.host, proc.stderr.decode(errors="replace"))
        return proc

    def retrying(self, what: str, fn: Callable[[int], T]) -> T:
        """Call ``fn(attempt)``; on a TransientSshError wait (exponential backoff) and call it again.

        ``fn`` must resume rather than restart (every step of a remote run does). After
        ``device.retries`` retries the last failure becomes a one-line DeviceUnreachable.
        """
        d = self.device
        for attempt in range(d.retries + 1):
            try:
                self.ensure_master()
                return fn(attempt)
            except TransientSshError as exc:
                self._master_checked = False  # the master went down with the connection: restart it
                if attempt == d.retries:
                    raise DeviceUnreachable(
                        f"{what}: the connection to device '{d.host}' failed {attempt + 1} times (last: {exc}); "
                        f"check that the device is up and `ssh {d.host} true` works"
                    ) from None
                delay = min(d.backoff_s * 2**attempt, d.backoff_max_s)
                self.retries_used += 1
                log.warning(
                    "%s: connection to %s lost (%s); retry %d/%d in %.1f s",
                    what,
                    d.host,
                    exc,
                    attempt + 1,
                    d.retries,
                    delay,
                )
                time.sleep(delay)
        raise AssertionError("unreachable")


def remote_word(word: str) -> str:
    """One shell-quoted word for the remote command line; ``~/rest`` becomes ``~/'rest'``."""
    if word.startswith("~/"):
        return "~/" + shlex.quote(word[2:]) if word[2:] else "~/"
    return shlex.quote(word)


def private_socket_dir() -> Path:
    """A folder only this user can reach, for the SSH master's socket; DeviceError when the one at
    the expected place belongs to someone else or is open to others."""
    uid = os.getuid()
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    base = None
    if runtime:
        with contextlib.suppress(OSError):
            st = os.lstat(runtime)
            if stat.S_ISDIR(st.st_mode) and st.st_uid == uid and not st.st_mode & 0o077:
                base = Path(runtime) / "edgeflow-ssh"
    folder = base or Path(tempfile.gettempdir()) / f"edgeflow-ssh-{uid}"
    with contextlib.suppress(FileExistsError):
        folder.mkdir(mode=0o700)
    st = os.lstat(folder)
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != uid or st.st_mode & 0o077:
        what = (
            "is not a folder"
            if not stat.S_ISDIR(st.st_mode)
            else f"belongs to uid {st.st_uid}"
            if st.st_uid != uid
            else f"has mode {stat.S_IMODE(st.st_mode):o}"
        )
        raise DeviceError(
            f"{folder} (the SSH connection-sharing folder) {what}, not a private folder of uid {uid}: "
            f"remove it (rm -r {folder}) or set device.multiplex=false"
        )
    return folder


def finish(proc: subprocess.Popen, host: str, stderr_sink: IO[bytes] | None = None) -> int:
    """Wait for ``proc`` and raise the classified error if ssh itself failed."""
    rc = proc.wait()
    err = proc.stderr.read() if proc.stderr else b""
    if stderr_sink is not None:
        stderr_sink.write(err)
    if rc == 255:
        raise classify_ssh_failure(host, err.decode(errors="replace"))
    return rc
