"""The ``device`` section: where device-bound stages run, and how edgeflow reaches the device.

Device-safe (Python 3.10, standard library only): the device side reads params.yaml too.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Literal

from edgeflow.core.config import require_finite, require_positive, validate_choice

DeviceKind = Literal["local", "ssh"]

# An SSH destination as ~/.ssh/config names it: an alias, or user@host. No leading '-' (it would be
# read as an ssh option) and nothing a shell or ssh_config token expansion would interpret.
_HOST_RE = re.compile(r"^[A-Za-z0-9_.][A-Za-z0-9_.@:\[\]+-]*$")
# The `ssh -o` options edgeflow lets params.yaml set (an allow-list: anything else, e.g.
# UserKnownHostsFile, KnownHostsCommand, ProxyCommand, is refused by name). Identity, user, port and
# proxies belong in ~/.ssh/config, which is the user's own and is not checked.
SSH_OPTIONS_ALLOWED = (
    "AddressFamily",
    "Compression",
    "ConnectionAttempts",
    "ConnectTimeout",
    "ControlPersist",
    "IPQoS",
    "IdentitiesOnly",
    "IdentityFile",
    "LogLevel",
    "Port",
    "RekeyLimit",
    "ServerAliveCountMax",
    "ServerAliveInterval",
    "TCPKeepAlive",
    "User",
)
# What a `-F` file given as device.ssh_config may hold besides those: host selection, known_hosts
# files (never /dev/null), and settings that keep host keys checked and auth by key.
SSH_CONFIG_FILE_ALLOWED = (
    *SSH_OPTIONS_ALLOWED,
    "CheckHostIP",
    "ControlMaster",
    "GlobalKnownHostsFile",
    "HashKnownHosts",
    "Host",
    "HostName",
    "Match",
    "ProxyJump",
    "UserKnownHostsFile",
)
# Settings allowed in a -F file with these values only (the safe ones).
_SAFE_VALUES = {
    "stricthostkeychecking": {"yes", "accept-new", "ask"},
    "batchmode": {"yes"},
    "passwordauthentication": {"no"},
    "kbdinteractiveauthentication": {"no"},
    "pubkeyauthentication": {"yes"},
    "preferredauthentications": {"publickey"},
}
_SAFE_KEY_RE = re.compile(r"^[A-Za-z][A-Za-z0-9]*$")
# `Match` criteria that only select; `exec` runs a command and is refused.
_MATCH_CRITERIA = {"all", "canonical", "final", "host", "originalhost", "user", "localuser", "localnetwork"}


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
    # Longest a stage may run on the device, in seconds; past it the device stops the stage and the
    # host fails with a one-line error (a hung engine build or eval never blocks `dvc repro` forever).
    stage_timeout_s: float = 14400.0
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
            stage_timeout_s=self.stage_timeout_s,
        )
        require_finite(
            backoff_s=self.backoff_s,
            backoff_max_s=self.backoff_max_s,
            stage_timeout_s=self.stage_timeout_s,
            pool_wait_s=self.pool_wait_s,
        )
        if self.retries < 0 or self.retries > 100:
            raise ValueError(f"retries must be in 0..100, got {self.retries}")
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
    """Raise ValueError unless ``opt`` is a ``Key=Value`` ssh option on edgeflow's allow-list."""
    if "=" not in opt:
        raise ValueError(f"ssh_options: {opt!r} must be Key=Value (e.g. ServerAliveCountMax=5)")
    key, value = (s.strip() for s in opt.split("=", 1))
    if not _SAFE_KEY_RE.match(key) or any(c in value for c in "\0\n\r"):
        raise ValueError(f"ssh_options: {opt!r} is not a valid ssh option")
    allowed = {k.lower(): k for k in SSH_OPTIONS_ALLOWED}
    if key.lower() not in allowed:
        raise ValueError(
            f"ssh_options: {key} is refused (edgeflow allows only {', '.join(SSH_OPTIONS_ALLOWED)}); "
            "put other settings in your own ~/.ssh/config"
        )


def _config_words(line: str) -> list[str]:
    """ssh_config's tokenizing, enough to check it: ``Key value…`` or ``Key=value``, quotes kept whole."""
    import shlex

    line = line.strip()
    m = re.match(r"^([A-Za-z][A-Za-z0-9]*)\s*(?:=\s*|\s+)(.*)$", line)
    if not m:
        return [line]
    try:
        rest = shlex.split(m.group(2), comments=True)
    except ValueError:
        rest = [m.group(2)]
    return [m.group(1), *rest]


def _null_file(value: str) -> bool:
    import os

    v = value.strip().strip('"')
    return v.lower() == "none" or os.path.realpath(os.path.expanduser(v)) == os.devnull


def check_ssh_config_file(path: str) -> None:
    """Raise ValueError naming the first setting of the ``-F`` file ``path`` edgeflow does not allow
    (commands it would run, known_hosts switched off, host-key checking or key auth weakened)."""
    import os

    p = os.path.expanduser(path)
    try:
        with open(p, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except OSError as exc:
        raise ValueError(
            f"ssh_config: cannot read {path} ({exc.strerror}); fix the path or leave it empty"
        ) from None
    allowed = {k.lower() for k in SSH_CONFIG_FILE_ALLOWED} | set(_SAFE_VALUES)
    for n, raw in enumerate(lines, 1):
        if not raw.strip() or raw.strip().startswith("#"):
            continue
        words = _config_words(raw)
        key = words[0].lower()
        where = f"ssh_config: {path} line {n}"
        if key not in allowed:
            raise ValueError(
                f"{where}: {words[0]} is refused (it could run commands or weaken host-key checking); "
                "put it in your own ~/.ssh/config and leave device.ssh_config empty"
            )
        values = [w.lower() for w in words[1:]]
        if key in _SAFE_VALUES and not (values and values[0] in _SAFE_VALUES[key]):
            raise ValueError(
                f"{where}: {words[0]} {' '.join(words[1:])} weakens host-key checking or key "
                f"authentication; valid: {', '.join(sorted(_SAFE_VALUES[key]))}"
            )
        if key in ("userknownhostsfile", "globalknownhostsfile") and any(_null_file(v) for v in words[1:]):
            raise ValueError(
                f"{where}: {words[0]} {' '.join(words[1:])} switches host-key checking off; name a real "
                "known_hosts file (ssh-keyscan the device, then check the fingerprint)"
            )
        if key == "match":
            bad = [w for w in values if not w.startswith("!") and w in ("exec",)]
            if bad or not values or values[0].lstrip("!") not in _MATCH_CRITERIA:
                raise ValueError(
                    f"{where}: Match {' '.join(words[1:])} is refused (Match exec runs a command)"
                )
