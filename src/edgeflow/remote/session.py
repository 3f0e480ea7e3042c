"""Host side of the agent protocol (see ``edgeflow.remote.agent``): send blobs into the device's
content store, run a stage there and follow its log, fetch its outputs — each step resumable, so a
retry after a dropped connection continues where the last attempt stopped.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import json
import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from edgeflow.core.artifacts import sha256_file
from edgeflow.core.errors import disk_full_error
from edgeflow.core.sections import DeviceConfig
from edgeflow.remote.ssh import DeviceError, SshClient, TransientSshError, classify_ssh_failure

log = logging.getLogger("edgeflow.remote")

_CHUNK = 1 << 20
# Space kept free on the device beyond what a transfer needs.
_DISK_SLACK_BYTES = 1 << 20
# The longest reply line the host reads from a device (tag and newline included). The longest an honest
# agent sends is a result with a run's output listing (about 100 bytes per file: some 80,000 files);
# its log lines come in pieces of at most 64 KiB (the agent's _LOG_PIECE). A longer line (a hostile
# device sending one endless line to exhaust the host's memory) is refused with one line.
MAX_REPLY_LINE_BYTES = 8 << 20
# The host's own deadline for a remote stage's answer: device.stage_timeout_s plus this grace (at least
# STAGE_ANSWER_GRACE_S, or STAGE_ANSWER_GRACE_FRACTION of the timeout when that is longer). The device
# stops the stage at stage_timeout_s and answers within about 40 s more (SIGTERM, then SIGKILL), plus
# the time to lay out the run folder; a device that keeps the connection open past the deadline (a
# hung or hostile agent) is given up on with one line, never waited on forever.
STAGE_ANSWER_GRACE_S = 90.0
STAGE_ANSWER_GRACE_FRACTION = 0.1


def stage_answer_grace_s(stage_timeout_s: float) -> float:
    """Seconds past ``device.stage_timeout_s`` the host waits for a remote stage's answer."""
    return max(STAGE_ANSWER_GRACE_S, STAGE_ANSWER_GRACE_FRACTION * stage_timeout_s)


class AgentError(DeviceError):
    """The device agent reported an error (disk full, missing blob …)."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


class AnswerTimeoutError(DeviceError):
    """The device did not answer within the host's deadline (a hung or hostile agent)."""


class ProtocolError(DeviceError):
    """The device's reply breaks the agent protocol: malformed, or not what the host asked for.

    The device is an untrusted peer (like the sender of a tar file): anything it says is checked
    before the host acts on it, and a reply that fails a check ends the step with this one line.
    """


def decode_reply(body: bytes, what: str, host: str) -> dict[str, Any]:
    """A JSON object from the device agent, or a one-line ProtocolError naming ``what`` it was."""
    try:
        obj = json.loads(body)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ProtocolError(
            f"device '{host}' sent a malformed {what} ({type(exc).__name__}: {str(exc)[:80]}); "
            "nothing was written — rerun `edgeflow device setup` so the device runs this edgeflow"
        ) from None
    if not isinstance(obj, dict):
        raise ProtocolError(
            f"device '{host}' sent a {what} that is not a JSON object ({type(obj).__name__}); "
            "nothing was written — rerun `edgeflow device setup` so the device runs this edgeflow"
        )
    return obj


def _agent_error(err: dict[str, Any]) -> AgentError:
    kind, message = err.get("kind", "error"), err.get("message", "device agent error")
    return AgentError(str(kind)[:40], str(message).replace("\n", " ")[:500])


class AgentStream:
    """A running agent command: write a request, read tagged lines and frames, drain stderr aside."""

    def __init__(
        self,
        client: SshClient,
        python: str,
        command: str,
        *,
        deadline: float | None = None,
        on_deadline: str = "",
    ) -> None:
        """``deadline``: a ``time.monotonic()`` instant after which the host stops waiting: the
        connection is killed and reading raises AnswerTimeoutError(``on_deadline``)."""
        self.client = client
        self.python = python
        self.proc = client.popen(client.agent_argv(python, command))
        self.stderr = bytearray()
        self._drain = threading.Thread(target=self._read_stderr, daemon=True)
        self._drain.start()
        self.expired = False
        self._on_deadline = on_deadline
        self._watchdog: threading.Timer | None = None
        if deadline is not None:
            self._watchdog = threading.Timer(max(0.0, deadline - time.monotonic()), self._expire)
            self._watchdog.daemon = True
            self._watchdog.start()

    def _expire(self) -> None:
        self.expired = True
        with contextlib.suppress(OSError):
            self.proc.kill()

    def _check_deadline(self) -> None:
        if self.expired:
            raise AnswerTimeoutError(self._on_deadline)

    def _stop_watchdog(self) -> None:
        if self._watchdog is not None:
            self._watchdog.cancel()

    def _read_stderr(self) -> None:
        assert self.proc.stderr is not None
        for chunk in iter(lambda: self.proc.stderr.read1(65536), b""):
            self.stderr += chunk

    def send(self, data: bytes) -> None:
        try:
            self.proc.stdin.write(data)
        except (BrokenPipeError, OSError):
            self.fail()

    def close_input(self) -> None:
        with contextlib.suppress(BrokenPipeError, OSError):
            self.proc.stdin.close()

    def readline(self) -> bytes:
        """One reply line; a line longer than MAX_REPLY_LINE_BYTES is a one-line ProtocolError."""
        line = self.proc.stdout.readline(MAX_REPLY_LINE_BYTES + 1)
        self._check_deadline()
        if not line:
            self.fail()
        if len(line) > MAX_REPLY_LINE_BYTES:
            self._stop_watchdog()
            self.close_input()
            self.proc.kill()
            self.proc.wait()
            raise ProtocolError(
                f"device '{self.client.device.host}' sent a reply line longer than "
                f"{MAX_REPLY_LINE_BYTES >> 20} MiB (the host's limit, MAX_REPLY_LINE_BYTES in "
                "edgeflow.remote.session); nothing was written — rerun `edgeflow device setup` so the "
                "device runs this edgeflow"
            )
        return line

    def read(self, n: int) -> bytes:
        data = self.proc.stdout.read(n)
        if len(data) < n:
            self.fail()
        return data

    def read1(self, n: int) -> bytes:
        """Up to ``n`` bytes (b"" at the end of the stream)."""
        return self.proc.stdout.read(n)

    def fail(self) -> None:
        """The stream broke: find out why (ssh's exit status and stderr) and raise accordingly."""
        self._check_deadline()
        self._stop_watchdog()
        self.close_input()
        try:
            rc = self.proc.wait(timeout=30)
        except Exception:
            self.proc.kill()
            rc = self.proc.wait()
        self._drain.join(timeout=5)
        err = self.stderr.decode(errors="replace")
        if rc == 255:
            raise classify_ssh_failure(self.client.device.host, err)
        if rc in (126, 127):  # the remote shell could not run the interpreter
            raise DeviceError(
                f"cannot run {self.python!r} on device '{self.client.device.host}' "
                f"({err.strip().splitlines()[-1] if err.strip() else f'exit {rc}'}): "
                "run `edgeflow device setup`, or set device.python / device.venv"
            )
        tail = err.strip().splitlines()[-1:] or [f"exit status {rc}"]
        # The agent died without answering (killed, or its Python is broken): retry once more.
        raise TransientSshError(f"device agent ended without a result ({tail[0]})")

    def result(self, on_line: Callable[[bytes], None] | None = None) -> dict[str, Any]:
        """Read lines until ``R`` (returned) or ``X`` (raised); ``L`` lines go to ``on_line``."""
        host = self.client.device.host
        while True:
            line = self.readline()
            tag, body = line[:1], line[1:]
            if tag == b"R":
                self._stop_watchdog()
                self.close_input()
                self.proc.wait()
                return decode_reply(body, "result", host)
            if tag == b"X":
                err = decode_reply(body, "error report", host)
                self._stop_watchdog()
                self.close_input()
                self.proc.wait()
                raise _agent_error(err)
            if tag == b"L":
                if on_line is not None:
                    on_line(body)
            else:
                self._stop_watchdog()
                self.close_input()
                self.proc.kill()
                raise ProtocolError(
                    f"device '{host}' sent an unknown reply line (tag {tag!r}); nothing was written — "
                    "rerun `edgeflow device setup` so the device runs this edgeflow"
                )


class DeviceSession:
    """The protocol steps against one device; every method is safe to call again after a failure."""

    def __init__(self, device: DeviceConfig, python: str | None = None) -> None:
        self.device = device
        self.client = SshClient(device)
        self.python = python or device.venv_python
        self.workdir = device.workdir
        self.bytes_sent = 0
        self.bytes_fetched = 0

    def call(self, command: str, request: Mapping[str, Any], python: str | None = None) -> dict[str, Any]:
        """One request/answer agent command."""
        s = AgentStream(self.client, python or self.python, command)
        s.send(json.dumps(request).encode() + b"\n")
        s.close_input()
        return s.result()

    # --------------------------------------------------------------------------------- send inputs

    def push(self, blobs: Mapping[str, Path | bytes]) -> None:
        """Make sure the device store holds every blob (sha256 → local file or bytes), resuming partial ones."""

        def size_of(p: Path | bytes) -> int:
            return len(p) if isinstance(p, bytes) else p.stat().st_size

        def attempt(_: int) -> None:
            state = self.call("have", {"workdir": self.workdir, "shas": sorted(blobs)})
            check_have_reply(state, self.device.host)
            complete = set(state["complete"])
            missing = {sha: p for sha, p in blobs.items() if sha not in complete}
            if not missing:
                return
            need = sum(size_of(p) - state["partial"].get(sha, 0) for sha, p in missing.items())
            if need + _DISK_SLACK_BYTES > state["free_bytes"]:
                raise AgentError(
                    "disk_full",
                    f"the device's disk is too full: the inputs need {need / 1e6:.1f} MB "
                    f"in {self.workdir}, "
                    f"{state['free_bytes'] / 1e6:.1f} MB free; free space or point device.workdir elsewhere",
                )
            log.info(
                "sending %d file(s), %.1f MB, to %s (%d already there)",
                len(missing),
                need / 1e6,
                self.device.host,
                len(complete),
            )
            s = AgentStream(self.client, self.python, "put")
            s.send(json.dumps({"workdir": self.workdir}).encode() + b"\n")
            for sha, p in sorted(missing.items(), key=lambda kv: kv[0]):
                size = size_of(p)
                offset = min(state["partial"].get(sha, 0), size)
                s.send(json.dumps({"sha": sha, "size": size, "offset": offset}).encode() + b"\n")
                with io.BytesIO(p) if isinstance(p, bytes) else open(p, "rb") as f:
                    f.seek(offset)
                    for block in iter(lambda f=f: f.read(_CHUNK), b""):
                        s.send(block)
                        self.bytes_sent += len(block)
            s.send(b'{"end": true}\n')
            s.close_input()
            try:
                s.result()
            except AgentError as exc:
                if exc.kind != "corrupt":
                    raise
                for sha, p in missing.items():
                    if isinstance(p, Path) and sha256_file(p) != sha:
                        raise DeviceError(
                            f"{p} changed while it was being sent to the device; "
                            "rerun once nothing writes to it"
                        ) from None
                raise TransientSshError(str(exc)) from None

        self.client.retrying("sending inputs", attempt)

    # ------------------------------------------------------------------------------------- run it

    def run_stage(self, request: dict[str, Any], on_log: Callable[[str], None]) -> dict[str, Any]:
        """Start (or re-attach to) the remote run and stream its log; returns its exit status.

        The host waits at most ``device.stage_timeout_s`` plus :func:`stage_answer_grace_s` for it,
        across retries (the device enforces the timeout itself; this is for a device that does not)."""
        offset = 0
        timeout_s = float(request.get("timeout_s") or self.device.stage_timeout_s)
        limit_s = timeout_s + stage_answer_grace_s(timeout_s)
        deadline = time.monotonic() + limit_s
        late = (
            f"device '{self.device.host}' did not answer within {limit_s:g} s "
            f"(device.stage_timeout_s={timeout_s:g} s + {limit_s - timeout_s:g} s grace): its agent hangs "
            "or is not edgeflow's; the host stopped waiting — check the device (`edgeflow device check`) "
            "and rerun"
        )

        def on_line(body: bytes) -> None:
            nonlocal offset
            head, _, text = body.rstrip(b"\n").partition(b"\t")
            if not head.isdigit():
                raise ProtocolError(
                    f"device '{self.device.host}' sent a malformed log line ({body[:40]!r}); "
                    "rerun `edgeflow device setup` so the device runs this edgeflow"
                )
            offset = int(head)
            on_log(text.decode(errors="replace"))

        def attempt(_: int) -> dict[str, Any]:
            if time.monotonic() >= deadline:
                raise AnswerTimeoutError(late)
            s = AgentStream(self.client, self.python, "run", deadline=deadline, on_deadline=late)
            # stdin stays open while the host waits: its EOF tells the device that this host is gone
            # (killed, interrupted), and the device stops the stage (edgeflow.remote.agent).
            s.send(json.dumps({**request, "offset": offset}).encode() + b"\n")
            with contextlib.suppress(BrokenPipeError, OSError):
                s.proc.stdin.flush()
            try:
                return s.result(on_line)
            except AgentError as exc:
                if exc.kind == "supervisor":  # the next attempt restarts the stage on the device
                    raise TransientSshError(str(exc)) from None
                raise
            finally:
                s._stop_watchdog()

        return self.client.retrying("running the stage", attempt)

    # ------------------------------------------------------------------------------ fetch outputs

    def list_outputs(self, run_dir: str, outs: list[str]) -> Any:
        return self.client.retrying(
            "listing outputs", lambda _: self.call("ls", {"run_dir": run_dir, "outs": outs})
        ).get("outs")

    def pull(self, run_dir: str, files: Mapping[str, tuple[int, Path]]) -> None:
        """Fetch run-relative files (→ (size, local path)), appending to partial local copies.

        ``files`` is the host's list: names, sizes and local paths it chose and checked. The device's
        frames must match it exactly (:func:`receive_files`).
        """

        def attempt(_: int) -> None:
            want = wanted(files)
            if not want:
                return
            s = AgentStream(self.client, self.python, "get")
            s.send(json.dumps({"run_dir": run_dir, "files": want}).encode() + b"\n")
            s.close_input()
            self.bytes_fetched += receive_files(s, want, files, self.device.host)
            s.result()

        self.client.retrying("fetching outputs", attempt)


def check_have_reply(state: dict[str, Any], host: str) -> None:
    """The ``have`` answer's shape: complete sha list, partial sha → bytes, free bytes."""
    ok = (
        isinstance(state.get("complete"), list)
        and all(isinstance(x, str) for x in state["complete"])
        and isinstance(state.get("partial"), dict)
        and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in state["partial"].values())
        and isinstance(state.get("free_bytes"), int)
    )
    if not ok:
        raise ProtocolError(
            f"device '{host}' answered the store query with a malformed reply; "
            "rerun `edgeflow device setup` so the device runs this edgeflow"
        )


def wanted(files: Mapping[str, tuple[int, Path]]) -> list[list[Any]]:
    """``[[name, offset], …]`` of the files still (partly) missing locally, in name order."""
    want = []
    for rel, (size, dest) in sorted(files.items()):
        have = dest.stat().st_size if dest.exists() else 0
        if have > size:
            dest.unlink()
            have = 0
        if have < size or not dest.exists():
            want.append([rel, have])
    return want


def receive_files(
    stream: Any, want: list[list[Any]], files: Mapping[str, tuple[int, Path]], host: str
) -> int:
    """Read one ``F`` frame per wanted file from ``stream`` and append its bytes; returns bytes read.

    Every frame must be the next file asked for, at the offset asked, with the size the host expects:
    the device never chooses a path, an offset or a length (a ProtocolError otherwise). A stream that
    ends early goes to ``stream.fail()`` (a dropped connection: retried and resumed). A full host disk
    is a one-line error naming the file.
    """
    got = 0
    for rel, have in want:
        size, dest = files[rel]
        line = stream.readline()
        if line[:1] == b"X":
            raise _agent_error(decode_reply(line[1:], "error report", host))
        if line[:1] != b"F":
            raise ProtocolError(
                f"device '{host}' sent {line[:20]!r} where the frame of {rel} was due; nothing was "
                "written to artifacts/ — rerun `edgeflow device setup` so the device runs this edgeflow"
            )
        head = decode_reply(line[1:], "file frame header", host)
        if head.get("path") != rel or head.get("offset") != have or head.get("size") != size:
            raise ProtocolError(
                f"device '{host}' sent {str(head.get('path'))[:80]!r} (offset {head.get('offset')!r}, "
                f"size {head.get('size')!r}) where {rel} from byte {have} of {size} was asked for; "
                "nothing was written to artifacts/"
            )
        try:
            dest.parent.mkdir(parents=True, exist_ok=True)
            with open(dest, "r+b" if dest.exists() else "wb") as f:
                f.truncate(have)
                f.seek(have)
                left = size - have
                while left > 0:
                    block = stream.read1(min(_CHUNK, left))
                    if not block:
                        f.flush()
                        stream.fail()
                    f.write(block)
                    left -= len(block)
                    got += len(block)
                f.flush()
                os.fsync(f.fileno())
        except OSError as exc:
            if exc.errno == errno.ENOSPC:
                with contextlib.suppress(OSError):
                    dest.unlink()
                raise disk_full_error(dest, exc, need_bytes=size - have) from None
            raise
    return got


def blob_index(tree: Mapping[str, Path | bytes]) -> tuple[dict[str, str], dict[str, Path | bytes]]:
    """(relative path → sha256, sha256 → local file or bytes) of a run's file tree."""
    rel_to_sha: dict[str, str] = {}
    blobs: dict[str, Path | bytes] = {}
    for rel, p in tree.items():
        sha = hashlib.sha256(p).hexdigest() if isinstance(p, bytes) else sha256_file(p)
        rel_to_sha[rel] = sha
        blobs.setdefault(sha, p)
    return rel_to_sha, blobs


class LogTail:
    """Keeps the last lines of the remote log (for error messages) while forwarding each one."""

    def __init__(self, n: int = 30) -> None:
        self.lines: deque[str] = deque(maxlen=n)

    def __call__(self, text: str) -> None:
        self.lines.append(text)
        log.info("[device] %s", text)

    def last_error(self) -> str:
        """The most telling line: the last non-empty one (a traceback ends with the exception)."""
        for line in reversed(self.lines):
            if line.strip():
                return line.strip()
        return "(no output)"
