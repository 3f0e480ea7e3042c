"""The ``device`` section: where device-bound stages run, and how edgeflow reaches the device.

Device-safe (Python 3.10, standard library only): the device side reads params.yaml too.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Literal

from edgeflow.core.config import require_positive, validate_choice

DeviceKind = Literal["local", "ssh"]

# An SSH destination as ~/.ssh/config names it: an alias, or user@host. No leading '-' (it would be
# read as an ssh option) and nothing a shell or ssh_config token expansion would interpret.
_HOST_RE = re.compile(r"^[A-Za-z0-9_.][A-Za-z0-9_.@:\[\]+-]*$")
# `ssh -o` options that would weaken host-key checking: refused, whatever the value given.
_UNSAFE_VALUES = {
    "stricthostkeychecking": {"no", "off", "false"},
    "userknownhostsfile": {"/dev/null", "none"},
    "globalknownhostsfile": {"/dev/null", "none"},
    "passwordauthentication": {"yes"},
    "kbdinteractiveauthentication": {"yes"},
    "batchmode": {"no"},
}
_SAFE_KEY_RE = re.compile(r"^[A-Za-z][A-Za-z0-9]*$")


@dataclass(frozen=True)
class DeviceConfig:
    # Where device-bound stages run: in place on this machine (local), or on a device over SSH.
    kind: DeviceKind = "local"
    # SSH destination: a host alias from ~/.ssh/config (its User, Port, IdentityFile, ProxyJump are used).
    host: str = ""
    # Memory the policy may use at inference on the device, in MB (the Orin Nano: 8 GB shared).
    memory_budget_mb: int = 8192
    # ssh client config file given as `ssh -F`; empty: the user's own ~/.ssh/config.
    ssh_config: str = ""
    # Extra `ssh -o Key=Value` options; any that would weaken host-key checking or key auth is refused.
    ssh_options: list[str] = field(default_factory=list)
    # Host-key policy: yes (the key must already be in known_hosts) or accept-new (trust on first use).
    host_key_checking: Literal["yes", "accept-new"] = "yes"
    # Seconds allowed for the TCP connection and SSH handshake.
    connect_timeout_s: int = 10
    # Seconds between SSH keepalives; a connection silent for 3 of them counts as dropped.
    keepalive_s: int = 10
    # Share one SSH connection between the steps of a run (OpenSSH ControlMaster); off: one per step.
    multiplex: bool = True
    # Work folder on the device (relative: to the remote login's home); holds store/, runs/, the venv.
    workdir: str = "edgeflow"
    # Python the device venv is created with (JetPack 6: python3 is 3.10 with TensorRT bindings).
    python: str = "python3"
    # The device venv, made by `edgeflow device setup` (relative: inside workdir).
    venv: str = "venv"
    # Retries of a transient SSH failure (refused, reset, closed) per step; each resumes where it stopped.
    retries: int = 4
    # Wait before the first retry in seconds; doubles on each retry up to backoff_max_s.
    backoff_s: float = 1.0
    # Longest wait between retries, in seconds.
    backoff_max_s: float = 30.0
    # Finished remote runs kept per stage on the device (for debugging); older ones are deleted.
    keep_runs: int = 3
    # A pool of devices (SSH host aliases) for concurrent stages (`dvc queue start -j N`): each stage
    # execution takes a free one, one stage per device at a time; empty: the pool is [host].
    hosts: list[str] = field(default_factory=list)
    # Seconds a stage waits for a free device of the pool before it fails (0: as long as it takes).
    pool_wait_s: float = 0.0

    def __post_init__(self) -> None:
        validate_choice("kind", self.kind, ("local", "ssh"))
        require_positive(
            memory_budget_mb=self.memory_budget_mb,
            connect_timeout_s=self.connect_timeout_s,
            keepalive_s=self.keepalive_s,
            backoff_s=self.backoff_s,
            backoff_max_s=self.backoff_max_s,
            keep_runs=self.keep_runs,
        )
        if self.retries < 0:
            raise ValueError(f"retries must be >= 0, got {self.retries}")
        if self.kind == "ssh":
            if not self.host and not self.hosts:
                raise ValueError(
                    "host is required for kind=ssh: an SSH host alias from ~/.ssh/config, e.g. host=jetson"
                )
            aliases = ([("host", self.host)] if self.host else []) + [("hosts", h) for h in self.hosts]
            for name, alias in aliases:
                if not isinstance(alias, str) or not _HOST_RE.match(alias):
                    raise ValueError(
                        f"{name}={alias!r} is not an SSH host alias (letters, digits, '._-@:'; "
                        "no leading '-', no spaces); put user/port/key in ~/.ssh/config"
                    )
        _check_pool(self.host, self.hosts, self.pool_wait_s)
        for name, value in (
            ("workdir", self.workdir),
            ("python", self.python),
            ("venv", self.venv),
            ("ssh_config", self.ssh_config),
        ):
            if any(c in value for c in "\0\n\r"):
                raise ValueError(f"{name} must not contain NUL or line breaks")
        if not self.workdir or not self.python or not self.venv:
            raise ValueError("workdir, python and venv must not be empty")
        for opt in self.ssh_options:
            check_ssh_option(opt)

    @property
    def pool(self) -> list[str]:
        """The devices a stage may take: ``hosts``, or ``[host]`` when no pool is given."""
        return list(self.hosts) if self.hosts else [self.host]

    @property
    def is_remote(self) -> bool:
        """Whether device-bound stages leave this machine."""
        return self.kind != "local"

    def remote_path(self, path: str) -> str:
        """``path`` on the device: absolute as given, relative ones inside ``workdir``."""
        if path.startswith("/"):
            return path
        return f"{self.workdir.rstrip('/')}/{path}"

    @property
    def venv_python(self) -> str:
        """The device venv's interpreter."""
        return f"{self.remote_path(self.venv).rstrip('/')}/bin/python"


def _check_pool(host: str, hosts: list[str], pool_wait_s: float) -> None:
    if len(set(hosts)) != len(hosts):
        dup = next(h for h in hosts if hosts.count(h) > 1)
        raise ValueError(f"hosts lists {dup!r} twice; each device of the pool once")
    if hosts and host and host not in hosts:
        raise ValueError(
            f"host={host!r} is not in hosts={hosts}; with a pool, set host='' (or to one of the pool)"
        )
    if pool_wait_s < 0:
        raise ValueError(f"pool_wait_s must be >= 0 (0 = wait as long as it takes), got {pool_wait_s}")


def check_ssh_option(opt: str) -> None:
    """Raise ValueError unless ``opt`` is a ``Key=Value`` ssh option that keeps host keys checked."""
    if "=" not in opt:
        raise ValueError(f"ssh_options: {opt!r} must be Key=Value (e.g. ServerAliveCountMax=5)")
    key, value = (s.strip() for s in opt.split("=", 1))
    if not _SAFE_KEY_RE.match(key) or any(c in value for c in "\0\n\r"):
        raise ValueError(f"ssh_options: {opt!r} is not a valid ssh option")
    bad = _UNSAFE_VALUES.get(key.lower(), set())
    if value.lower() in bad:
        raise ValueError(
            f"ssh_options: {opt!r} would weaken host-key checking or key authentication; "
            "add the device's key to known_hosts instead (ssh-keyscan, then check the fingerprint)"
        )
