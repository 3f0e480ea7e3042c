"""The device half of edgeflow's remote execution: one self-contained file, standard library only.

The host runs it over SSH as ``<python> -c <this file's source> <command>`` (the source travels with
every call, so the device always runs the host's version and needs nothing installed to be probed or
set up). Requests come as JSON on stdin; answers are lines on stdout:

    R<json>              the result (last line)
    X<json>              an error the host shows the user ({"kind": …, "message": …}; exit status 3)
    L<offset>\\t<text>   a log line of the remote stage (offset: bytes of its log read so far)
    F<json>              a file frame header ({"path", "offset", "size"}), followed by the raw bytes

Commands: ``probe`` (what `edgeflow device check` reports), ``have`` (which blobs the content store
already holds, and partial ones' sizes), ``put`` (receive blobs, resuming partial ones; each is
sha256-checked before it is renamed into the store), ``run`` (materialise a run folder from the store
and start the stage under a detached supervisor, or re-attach to it after a dropped connection, and
follow its log), ``ls`` / ``get`` (list and send a finished run's outputs, resuming at an offset),
``install`` (create the device venv and pip-install wheels from the store), ``gc`` (free the store
of blobs no kept run uses, and optionally of old runs).

A run's host is attached while an agent ``run`` follows its log for it: that agent keeps its stdin
open (the host's end of the SSH channel) and touches ``<run>/attached`` twice a second. When the host
goes away (its process killed, Ctrl-C, the connection closed) stdin reaches EOF and the follower ends.
The supervisor stops a stage that has had no host attached for the request's ``orphan_timeout_s``
(the host's whole reconnect window), and a new run for the same device first stops any run of that
device left without a host (the pool on the host handed the device on, so its old holder is gone),
so no stage ever shares a device with an orphan.

Runs on Python 3.10 with nothing but the standard library; it never imports edgeflow, torch or mlflow.
"""

import contextlib
import errno
import hashlib
import json
import os
import platform
import select
import shutil
import signal
import subprocess
import sys
import time

PROTOCOL = 1
_CHUNK = 1 << 20
# A stage's log line longer than this (a progress bar redrawn with \r for hours) is sent in pieces, so
# no reply line comes near the host's limit (edgeflow.remote.session.MAX_REPLY_LINE_BYTES).
_LOG_PIECE = 64 << 10


class AgentError(Exception):
    def __init__(self, kind, message):
        super().__init__(message)
        self.kind = kind


class HostGone(Exception):
    """The host's end of the connection closed while the agent followed a run (nobody to answer)."""


def _emit(tag, payload):
    out = sys.stdout.buffer
    out.write(tag.encode() + json.dumps(payload, sort_keys=True).encode() + b"\n")
    out.flush()


def _path(p):
    """A device path as the host wrote it: ``~/`` is the login's home, relative is from the login dir."""
    return os.path.expanduser(p) if p.startswith("~") else p


def _read_request():
    data = sys.stdin.buffer.readline()
    if not data:
        raise AgentError("protocol", "empty request")
    return json.loads(data)


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_CHUNK), b""):
            h.update(block)
    return h.hexdigest()


def _disk_full(where, exc):
    try:
        free = shutil.disk_usage(where).free
    except OSError:
        free = -1
    return AgentError(
        "disk_full", f"the device's disk is full at {where} ({free / 1e6:.1f} MB free): {exc.strerror}"
    )


def _write_text(path, text):
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, path)


def _write_json(path, data):
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(data, f, sort_keys=True)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------------- probe


def _version(dist):
    try:
        from importlib import metadata

        return metadata.version(dist)
    except Exception:
        return None


def _meminfo():
    out = {}
    with contextlib.suppress(OSError), open("/proc/meminfo", encoding="ascii") as f:
        for line in f:
            key, _, rest = line.partition(":")
            if key in ("MemTotal", "MemAvailable", "SwapTotal", "SwapFree"):
                out[key] = int(rest.split()[0]) // 1024  # kB → MB
    return {
        "total_mb": out.get("MemTotal"),
        "available_mb": out.get("MemAvailable"),
        "swap_total_mb": out.get("SwapTotal"),
        "swap_free_mb": out.get("SwapFree"),
    }


def _read_text(path):
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return f.read().strip("\0\n ")
    except OSError:
        return None


def probe(req):
    import importlib.util

    info = {
        "protocol": PROTOCOL,
        "python": platform.python_version(),
        "python_executable": sys.executable,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "hostname": platform.node(),
        "cpu_count": os.cpu_count(),
        "memory": _meminfo(),
        "tegrastats": shutil.which("tegrastats")
        or ("/usr/bin/tegrastats" if os.path.exists("/usr/bin/tegrastats") else None),
        "jetson_model": _read_text("/proc/device-tree/model"),
        "l4t_release": (_read_text("/etc/nv_tegra_release") or "").splitlines()[0:1] or None,
        "edgeflow": _version("edgeflow"),
        "packages": {
            d: _version(d)
            for d in (
                "numpy",
                "onnx",
                "onnxruntime",
                "onnxruntime-gpu",
                "tensorrt",
                "opencv-python-headless",
                "PyGObject",
                "psutil",
                "pyyaml",
            )
        },
        "torch_importable": importlib.util.find_spec("torch") is not None,
        "lerobot_importable": importlib.util.find_spec("lerobot") is not None,
        "gst_launch": shutil.which("gst-launch-1.0"),
    }
    workdir = _path(req.get("workdir") or ".")
    probe_dir = workdir if os.path.isdir(workdir) else os.path.dirname(os.path.abspath(workdir)) or "/"
    with contextlib.suppress(OSError):
        info["disk_free_mb"] = shutil.disk_usage(probe_dir).free // 1_000_000
    # Imports that answer "which backends work here" (each in isolation: one broken package must not
    # hide the others).
    try:
        import onnxruntime as ort

        info["onnxruntime_providers"] = list(ort.get_available_providers())
    except Exception as exc:
        info["onnxruntime_providers"] = None
        info["onnxruntime_error"] = f"{type(exc).__name__}: {exc}"
    try:
        import tensorrt as trt

        info["tensorrt"] = trt.__version__
    except Exception:
        info["tensorrt"] = None
    try:
        import gi

        gi.require_version("Gst", "1.0")
        from gi.repository import Gst

        Gst.init(None)
        info["gstreamer"] = Gst.version_string()
        info["gstreamer_appsink"] = Gst.ElementFactory.find("appsink") is not None
    except Exception as exc:
        info["gstreamer"] = None
        info["gstreamer_error"] = f"{type(exc).__name__}: {exc}"[:200]
    try:
        import cv2

        build = cv2.getBuildInformation()
        info["opencv"] = cv2.__version__
        info["opencv_gstreamer"] = any("GStreamer" in ln and "YES" in ln for ln in build.splitlines())
    except Exception:
        info["opencv"] = None
    return info


# ------------------------------------------------------------------------------------- content store


def _store(workdir):
    d = os.path.join(_path(workdir), "store")
    try:
        os.makedirs(d, exist_ok=True)
    except OSError as exc:
        if exc.errno == errno.ENOSPC:
            raise _disk_full(_path(workdir), exc) from exc
        raise AgentError("workdir", f"cannot create the device work folder {d}: {exc.strerror}") from exc
    return d


def have(req):
    store = _store(req["workdir"])
    complete, partial = [], {}
    for sha in req["shas"]:
        if os.path.exists(os.path.join(store, sha)):
            complete.append(sha)
        else:
            with contextlib.suppress(OSError):
                partial[sha] = os.path.getsize(os.path.join(store, ".part-" + sha))
    return {"complete": complete, "partial": partial, "free_bytes": shutil.disk_usage(store).free}


def put(req):
    """Receive frames ``F{"sha", "size", "offset"}`` + bytes until ``{"end": true}``."""
    store = _store(req["workdir"])
    src = sys.stdin.buffer
    stored = 0
    while True:
        line = src.readline()
        if not line:
            raise AgentError("protocol", "transfer ended early")  # the connection dropped: host retries
        head = json.loads(line)
        if head.get("end"):
            return {"stored": stored}
        sha, size, offset = head["sha"], head["size"], head["offset"]
        part = os.path.join(store, ".part-" + sha)
        final = os.path.join(store, sha)
        try:
            with open(part, "ab") as f:
                if f.tell() < offset:
                    raise AgentError("protocol", f"resume offset {offset} beyond partial blob {sha[:12]}")
                f.truncate(offset)
                f.seek(offset)
                left = size - offset
                while left > 0:
                    block = src.read(min(_CHUNK, left))
                    if not block:
                        raise AgentError("protocol", "transfer ended early")
                    f.write(block)
                    left -= len(block)
                f.flush()
                os.fsync(f.fileno())
        except OSError as exc:
            if exc.errno == errno.ENOSPC:
                with contextlib.suppress(OSError):
                    os.unlink(part)
                raise _disk_full(store, exc) from exc
            raise
        if _sha256(part) != sha:
            os.unlink(part)
            raise AgentError(
                "corrupt", f"blob {sha[:12]} arrived corrupted (sha256 mismatch); it will be resent"
            )
        os.chmod(part, 0o444)
        os.replace(part, final)
        stored += 1


def _materialise(store, tree, dest):
    """Fill ``dest`` with ``tree`` (relative path → sha256) from the store: hard links, else copies."""
    tmp = f"{dest}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        for rel, sha in sorted(tree.items()):
            if rel.startswith("/") or ".." in rel.split("/"):
                raise AgentError("protocol", f"refusing path outside the run folder: {rel!r}")
            target = os.path.join(tmp, rel)
            os.makedirs(os.path.dirname(target), exist_ok=True)
            blob = os.path.join(store, sha)
            if not os.path.exists(blob):
                raise AgentError("missing", f"blob {sha[:12]} for {rel} is not in the device store")
            try:
                os.link(blob, target)
            except OSError:
                shutil.copyfile(blob, target)
        os.replace(tmp, dest)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if exc.errno == errno.ENOSPC:
            raise _disk_full(os.path.dirname(dest), exc) from exc
        raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# ----------------------------------------------------------------------------------------------- run


def _pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie is not alive; /proc tells (Linux).
    stat = _read_text(f"/proc/{pid}/stat")
    return not (stat and stat.rsplit(")", 1)[-1].split()[0] == "Z")


def _prune_runs(runs, prefix, keep, current):
    names = sorted(
        (n for n in os.listdir(runs) if n.startswith(prefix) and n != current and ".tmp-" not in n),
        key=lambda n: os.path.getmtime(os.path.join(runs, n)),
    )
    finished = [n for n in names if os.path.exists(os.path.join(runs, n, "exit.json"))]
    for name in finished[: max(0, len(finished) - keep)]:
        shutil.rmtree(os.path.join(runs, name), ignore_errors=True)


def run(req):
    workdir = _path(req["workdir"])
    store = _store(workdir)
    runs = os.path.join(workdir, "runs")
    os.makedirs(runs, exist_ok=True)
    run_dir = os.path.join(runs, req["run"])
    if not os.path.isdir(run_dir):
        _materialise(store, req["tree"], run_dir)
        _write_json(
            os.path.join(run_dir, "spec.json"),
            {
                "argv": req["argv"],
                "env": req.get("env", {}),
                "timeout_s": req.get("timeout_s"),
                # The device (host alias) the run was sent to, and how long it may run with no host.
                "device": req.get("device", ""),
                "orphan_timeout_s": req.get("orphan_timeout_s"),
            },
        )
        _write_json(os.path.join(run_dir, "tree.json"), req["tree"])  # what `gc` keeps for this run
        _prune_runs(runs, req["stage_prefix"], req.get("keep_runs", 3), req["run"])
    _touch(os.path.join(run_dir, "attached"))  # this connection is the run's host now
    while True:
        state = _supervisor_state(run_dir)
        if state in ("done", "alive"):
            break
        if state == "starting":  # another connection is starting it right now
            time.sleep(0.05)
            continue
        # Never started, or its starter or supervisor died (a connection cut at the wrong moment, a
        # reboot): start it (again). Outputs are written atomically, so a restart is safe. First, no
        # stage left running on this device by a host that went away may share it.
        _stop_orphans(runs, req["run"], req.get("device", ""), run_dir)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(os.path.join(run_dir, "started"))
        with contextlib.suppress(FileNotFoundError):
            os.unlink(os.path.join(run_dir, "supervisor.pid"))
        _ensure_started(run_dir)
    status = _follow(run_dir, req.get("offset", 0))
    if status.get("returncode") == 0 and req.get("outs"):
        status["outputs"] = ls({"run_dir": run_dir, "outs": req["outs"]})["outs"]  # saves a round trip
    return status


# A run marked started whose supervisor has not written its pid within this time has lost its starter.
_START_GRACE_S = 5.0
# A follower touches <run>/attached this often; a run whose file is older than _DETACHED_S has no host.
_HEARTBEAT_S = 0.5
_DETACHED_S = 3.0
# How long a new run waits for another run's follower to notice its host is gone before it calls
# the device busy, and for a stopped orphan to end (the supervisor's SIGTERM, then SIGKILL, grace).
_ATTACHED_WAIT_S = 10.0
_ORPHAN_END_WAIT_S = 60.0


def _touch(path):
    with contextlib.suppress(OSError):
        with open(path, "a", encoding="ascii"):
            pass
        os.utime(path)


def _last_attached(run_dir):
    """When a host last followed the run (its ``attached`` file's time; else when it was started)."""
    for name in ("attached", "started", "spec.json"):
        with contextlib.suppress(OSError):
            return os.path.getmtime(os.path.join(run_dir, name))
    return 0.0


def _attached(run_dir):
    return time.time() - _last_attached(run_dir) < _DETACHED_S


def _stop_orphans(runs, current, device, run_dir):
    """Stop every live run of ``device`` (other than ``current``) whose host is gone; wait for each to
    end. A run whose host is still attached makes the device busy (one line, not retried)."""
    for name in sorted(os.listdir(runs)):
        other = os.path.join(runs, name)
        if name == current or ".tmp-" in name or _supervisor_state(other) != "alive":
            continue
        try:
            with open(os.path.join(other, "spec.json"), encoding="utf-8") as f:
                spec = json.load(f)
        except (OSError, ValueError):
            spec = {}
        if spec.get("device", "") != device:
            continue  # another alias's run (a test's shared work folder; a real device has one alias)
        waited = time.time()
        while _attached(other) and time.time() - waited < _ATTACHED_WAIT_S:
            time.sleep(0.1)
        if _attached(other):
            raise AgentError(
                "device_busy",
                f"device '{device}' is running {name} for a host that is still connected; the pool's "
                "lock dir (EDGEFLOW_DEVICE_LOCK_DIR) must be shared by every host that uses this device",
            )
        _write_text(os.path.join(other, "stop"), f"{current} took the device: this run's host is gone\n")
        deadline = time.time() + _ORPHAN_END_WAIT_S
        while _supervisor_state(other) == "alive" and time.time() < deadline:
            time.sleep(0.1)
        with contextlib.suppress(OSError), open(os.path.join(run_dir, "stage.log"), "ab") as log:
            log.write(
                f"edgeflow device agent: stopped {name}, left running on this device by a host that went "
                "away, before starting this stage\n".encode()
            )


def _supervisor_state(run_dir):
    if os.path.exists(os.path.join(run_dir, "exit.json")):
        return "done"
    try:
        started_at = os.path.getmtime(os.path.join(run_dir, "started"))
    except FileNotFoundError:
        return "new"
    pid_text = _read_text(os.path.join(run_dir, "supervisor.pid"))
    if pid_text:
        if _pid_alive(int(pid_text)):
            return "alive"
        return "done" if os.path.exists(os.path.join(run_dir, "exit.json")) else "dead"
    return "starting" if time.time() - started_at < _START_GRACE_S else "dead"


def _ensure_started(run_dir):
    started = os.path.join(run_dir, "started")
    try:
        fd = os.open(started, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return  # a supervisor owns this run (or did: _follow notices a dead one)
    os.close(fd)
    # Double fork: the supervisor is re-parented away from this SSH session at once, so a dropped
    # connection (or a killed sshd) does not take the running stage with it.
    sys.stdout.flush()
    child = os.fork()
    if child == 0:
        try:
            os.setsid()
            if os.fork() == 0:
                devnull = os.open(os.devnull, os.O_RDWR)
                for fd in (0, 1, 2):
                    os.dup2(devnull, fd)
                _supervise(run_dir)
        finally:
            os._exit(0)
    os.waitpid(child, 0)
    for _ in range(200):
        if os.path.exists(os.path.join(run_dir, "supervisor.pid")):
            return
        time.sleep(0.01)


def _supervise(run_dir):
    with open(os.path.join(run_dir, "spec.json"), encoding="utf-8") as f:
        spec = json.load(f)
    _write_text(os.path.join(run_dir, "supervisor.pid"), str(os.getpid()))
    env = dict(os.environ)
    env.update(spec.get("env", {}))
    env["PYTHONPATH"] = os.path.join(run_dir, "src")
    rc = 127
    stopped = None  # why the agent stopped the stage: timeout, orphaned (no host), replaced
    timeout = spec.get("timeout_s")
    orphan_timeout = spec.get("orphan_timeout_s")
    with open(os.path.join(run_dir, "stage.log"), "ab", buffering=0) as log:
        try:
            proc = subprocess.Popen(
                spec["argv"],
                cwd=run_dir,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # its own process group: a timeout stops all of it
            )
        except OSError as exc:
            log.write(f"edgeflow device agent: cannot start {spec['argv'][0]}: {exc}\n".encode())
        else:
            _write_text(os.path.join(run_dir, "stage.pid"), str(proc.pid))
            deadline = time.monotonic() + timeout if timeout else None
            while True:
                try:
                    rc = proc.wait(timeout=0.25)
                    break
                except subprocess.TimeoutExpired:
                    pass
                if deadline is not None and time.monotonic() >= deadline:
                    stopped = "timeout"
                    why = f"the stage ran past device.stage_timeout_s={timeout:g} s"
                elif os.path.exists(os.path.join(run_dir, "stop")):
                    stopped = "replaced"
                    why = _read_text(os.path.join(run_dir, "stop")) or "asked to stop"
                elif orphan_timeout and time.time() - _last_attached(run_dir) > orphan_timeout:
                    stopped = "orphaned"
                    why = (
                        f"no host has followed the stage for {orphan_timeout:g} s "
                        "(device.orphan_timeout_s): its host is gone"
                    )
                else:
                    continue
                log.write(f"edgeflow device agent: {why}; stopping it\n".encode())
                for sig, grace in ((signal.SIGTERM, 10), (signal.SIGKILL, 30)):
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(proc.pid, sig)
                    try:
                        rc = proc.wait(timeout=grace)
                        break
                    except subprocess.TimeoutExpired:
                        continue
                break
        timed_out = stopped == "timeout"
        if rc < 0 and stopped is None:
            with contextlib.suppress(ValueError):
                log.write(
                    f"edgeflow device agent: the stage was killed by {signal.Signals(-rc).name}\n".encode()
                )
    _write_json(
        os.path.join(run_dir, "exit.json"),
        {
            "returncode": rc,
            "finished_unix_s": time.time(),
            "timed_out": timed_out,
            # The stage lost its host (no follower for orphan_timeout_s, or a new run took the device).
            "orphaned": stopped in ("orphaned", "replaced"),
        },
    )


def _follow(run_dir, offset):
    """Stream the stage's log from ``offset`` until its exit status is written."""
    log_path = os.path.join(run_dir, "stage.log")
    exit_path = os.path.join(run_dir, "exit.json")
    out = sys.stdout.buffer
    attached = os.path.join(run_dir, "attached")
    pending = b""
    dead_checks = 0
    beat = 0.0
    while True:
        if time.monotonic() - beat >= _HEARTBEAT_S:
            _check_host(run_dir)
            _touch(attached)
            beat = time.monotonic()
        finished = os.path.exists(exit_path)
        with contextlib.suppress(FileNotFoundError), open(log_path, "rb") as f:
            f.seek(offset + len(pending))
            pending += f.read()
        *lines, rest = pending.split(b"\n")
        for line in lines:
            while len(line) > _LOG_PIECE:
                offset += _LOG_PIECE
                out.write(b"L%d\t" % offset + line[:_LOG_PIECE].replace(b"\r", b"") + b"\n")
                line = line[_LOG_PIECE:]
            offset += len(line) + 1
            out.write(b"L%d\t" % offset + line.replace(b"\r", b"") + b"\n")
        while len(rest) >= _LOG_PIECE:  # a line still being written, already long
            offset += _LOG_PIECE
            out.write(b"L%d\t" % offset + rest[:_LOG_PIECE].replace(b"\r", b"") + b"\n")
            rest = rest[_LOG_PIECE:]
        pending = rest
        if finished:
            if pending:
                offset += len(pending)
                out.write(b"L%d\t" % offset + pending.replace(b"\r", b"") + b"\n")
            out.flush()
            with open(exit_path, encoding="utf-8") as f:
                status = json.load(f)
            status["log_bytes"] = offset
            return status
        out.flush()
        if _supervisor_state(run_dir) == "dead":
            dead_checks += 1
            if dead_checks > 3:
                # The host retries; `run` then restarts the stage.
                raise AgentError(
                    "supervisor", "the stage's supervisor on the device died without an exit status"
                )
        else:
            dead_checks = 0
        time.sleep(0.05)


def _check_host(run_dir):
    """Raise HostGone when the host's end of stdin is closed (the host kept it open while it waits)."""
    try:
        fd = sys.stdin.fileno()
    except (AttributeError, OSError, ValueError):
        return  # no stdin to watch (the agent's functions called in-process): nothing tells
    try:
        readable, _, _ = select.select([fd], [], [], 0)
        if readable and not os.read(fd, 65536):
            raise HostGone(run_dir)
    except OSError:
        raise HostGone(run_dir) from None


# ------------------------------------------------------------------------------------------- outputs


def ls(req):
    run_dir = _path(req["run_dir"])
    outs = {}
    for rel in req["outs"]:
        d = os.path.join(run_dir, rel)
        if not os.path.isdir(d):
            outs[rel] = {"exists": False}
            continue
        files = {}
        for root, dirs, names in os.walk(d):
            dirs.sort()
            for name in sorted(names):
                p = os.path.join(root, name)
                files[os.path.relpath(p, d).replace(os.sep, "/")] = os.path.getsize(p)
        manifest = os.path.join(d, "manifest.json")
        entry = {"exists": True, "files": files}
        if os.path.isfile(manifest):
            entry["manifest_sha256"] = _sha256(manifest)
        outs[rel] = entry
    return {"outs": outs}


def get(req):
    run_dir = _path(req["run_dir"])
    out = sys.stdout.buffer
    for rel, offset in req["files"]:
        if rel.startswith("/") or ".." in rel.split("/"):
            raise AgentError("protocol", f"refusing path outside the run folder: {rel!r}")
        p = os.path.join(run_dir, rel)
        size = os.path.getsize(p)
        offset = min(offset, size)
        out.write(b"F" + json.dumps({"path": rel, "offset": offset, "size": size}).encode() + b"\n")
        with open(p, "rb") as f:
            f.seek(offset)
            left = size - offset
            while left > 0:
                block = f.read(min(_CHUNK, left))
                out.write(block)
                left -= len(block)
    out.flush()
    return {"sent": len(req["files"])}


# ------------------------------------------------------------------------------------------- install


def install(req):
    """Create the venv with the device's Python if missing; pip-install the given wheels into it."""
    workdir = _path(req["workdir"])
    store = _store(workdir)
    venv = _path(req["venv"])
    wheels_dir = os.path.join(workdir, "wheels")
    tmp_tree = {name: sha for name, sha in req["wheels"].items()}
    shutil.rmtree(wheels_dir, ignore_errors=True)
    _materialise(store, tmp_tree, wheels_dir)
    steps = []
    if not os.path.exists(os.path.join(venv, "bin", "python")):
        steps.append([_path(req["python"]), "-m", "venv", venv])
    py = os.path.join(venv, "bin", "python")
    pip = [py, "-m", "pip", "install", "--disable-pip-version-check", "--no-input"]
    if req.get("offline"):
        pip += ["--no-index", "--find-links", wheels_dir]
    elif req.get("find_links"):  # online with a wheelhouse: its wheels first, the index for the rest
        pip += ["--find-links", wheels_dir]
    main_wheel = os.path.join(wheels_dir, req["edgeflow_wheel"])
    deps = pip + (["-c", os.path.join(wheels_dir, req["constraints"])] if req.get("constraints") else [])
    steps.append(deps + [main_wheel + "[" + req.get("extras", "device") + "]"])
    # Same version, new code: reinstall edgeflow itself without touching its dependencies.
    steps.append(pip + ["--no-deps", "--force-reinstall", main_wheel])
    out = sys.stdout.buffer
    for argv in steps:
        out.write(b"L0\t$ " + " ".join(argv).encode() + b"\n")
        out.flush()
        env = dict(os.environ, PIP_CONFIG_FILE=os.devnull) if req.get("offline") else None
        proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env
        )
        tail = []
        for line in proc.stdout:
            out.write(b"L0\t" + line.rstrip(b"\n") + b"\n")
            out.flush()
            tail = (tail + [line.decode(errors="replace").strip()])[-5:]
        if proc.wait() != 0:
            kind = "disk_full" if any("No space left" in t for t in tail) else "install"
            hint = " (Debian/JetPack: apt-get install python3-venv)" if "ensurepip" in " ".join(tail) else ""
            raise AgentError(
                kind, f"`{' '.join(argv[:4])} …` failed on the device{hint}: {tail[-1] if tail else ''}"
            )
    return {"venv": venv, "python": py}


# ------------------------------------------------------------------------------------------------ gc

# A partial blob untouched this long is an abandoned transfer.
_PART_MAX_AGE_S = 3600.0


def gc(req):
    """Free the device store: blobs no kept run (``runs/*/tree.json``) nor the venv's wheels refer to,
    abandoned partial blobs, and with ``keep_runs`` the finished runs beyond the newest N per stage."""
    workdir = _path(req["workdir"])
    store = _store(workdir)
    runs = os.path.join(workdir, "runs")
    dry = bool(req.get("dry_run"))
    removed_runs = []
    keep = req.get("keep_runs")
    if keep is not None and os.path.isdir(runs):
        by_stage = {}
        for name in os.listdir(runs):
            d = os.path.join(runs, name)
            if ".tmp-" in name or not os.path.exists(os.path.join(d, "exit.json")):
                continue  # running, or being materialised: never touched
            by_stage.setdefault(name.rsplit("-", 2)[0], []).append(name)
        for names in by_stage.values():
            names.sort(key=lambda n: os.path.getmtime(os.path.join(runs, n)))
            for name in names[: max(0, len(names) - int(keep))]:
                removed_runs.append(name)
                if not dry:
                    shutil.rmtree(os.path.join(runs, name), ignore_errors=True)
    referenced = set()
    if os.path.isdir(runs):
        for name in os.listdir(runs):
            if name in removed_runs and not dry:
                continue
            # An older run without tree.json keeps what it hard-links (the nlink check below).
            tree = os.path.join(runs, name, "tree.json")
            if os.path.isfile(tree):
                with contextlib.suppress(OSError, ValueError), open(tree, encoding="utf-8") as f:
                    referenced.update(v for v in json.load(f).values() if isinstance(v, str))
    removed, freed, kept = 0, 0, 0
    now = time.time()
    for name in sorted(os.listdir(store)):
        p = os.path.join(store, name)
        try:
            st = os.stat(p)
        except OSError:
            continue
        if name.startswith(".part-"):
            stale = now - st.st_mtime > _PART_MAX_AGE_S
        else:
            # A blob hard-linked into a run or the wheels folder (nlink > 1) is in use.
            stale = name not in referenced and st.st_nlink <= 1
        if stale:
            removed += 1
            freed += st.st_size
            if not dry:
                with contextlib.suppress(OSError):
                    os.unlink(p)
        else:
            kept += 1
    return {
        "removed_blobs": removed,
        "freed_bytes": freed,
        "kept_blobs": kept,
        "removed_runs": removed_runs,
        "dry_run": dry,
        "free_bytes": shutil.disk_usage(store).free,
    }


COMMANDS = {
    "probe": probe,
    "have": have,
    "put": put,
    "run": run,
    "ls": ls,
    "get": get,
    "install": install,
    "gc": gc,
}


def main(argv):
    try:
        if not argv or argv[0] not in COMMANDS:
            raise AgentError("protocol", f"unknown agent command {argv[:1]}; known: {', '.join(COMMANDS)}")
        req = _read_request()
        result = COMMANDS[argv[0]](req)
        _emit("R", result)
        return 0
    except AgentError as exc:
        _emit("X", {"kind": exc.kind, "message": str(exc)})
        return 3
    except (BrokenPipeError, HostGone):
        return 4  # the host went away; it retries and resumes (or the run's supervisor stops the stage)
    except OSError as exc:
        if exc.errno == errno.ENOSPC:
            _emit("X", {"kind": "disk_full", "message": f"the device's disk is full: {exc}"})
        else:
            _emit("X", {"kind": "os", "message": f"{type(exc).__name__}: {exc}"})
        return 3


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
