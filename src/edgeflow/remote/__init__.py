"""Device-bound stages on a remote device over SSH (the system OpenSSH client).

With ``device=jetson`` (or any ``device.kind: ssh`` whose ``device.host`` is an alias from
``~/.ssh/config``), a device-bound stage (one whose config reads ``device``: build-engine, fidelity,
benchmark, eval, camera-bench) run by ``dvc repro`` sends its inputs to the device, runs the same
stage code there with the same resolved params, streams the device's log with a ``[device] `` prefix,
brings the outputs back, verifies them against the device's manifest (sha256) and promotes them
atomically: DVC sees an ordinary local stage. Transient SSH failures are retried with backoff and
resumed; nothing partial ever lands in ``artifacts/``. MLflow is recorded on the host (the device
runs with ``EDGEFLOW_TRACKING=0``; its metrics.json is logged into the host's run).

Set up once::

    # ~/.ssh/config — user, port, key and jump host live here, not in edgeflow's config
    Host jetson
        HostName 192.168.1.42
        User nvidia
        IdentityFile ~/.ssh/id_ed25519
        # ProxyJump bastion

    ssh jetson true                                   # accept and check the host key once
    edgeflow device check --host jetson               # Python, ORT providers, TensorRT, GStreamer, memory
    make device-env                                   # (x86_64 loopback only) wheels for Python 3.10
    edgeflow device setup --host jetson --online      # or --wheelhouse DIR for an offline device
    dvc exp run -S device=jetson                      # or: edgeflow config compose device=jetson

On the device, runs live in ``<workdir>/runs/<stage>-<time>-<id>/`` (the last ``keep_runs`` per stage
are kept, with ``stage.log``), blobs in ``<workdir>/store/<sha256>``, the venv in ``<workdir>/venv``.

The ``device`` section it reads is a shared section, ``edgeflow.core.sections.DeviceConfig``.
Modules: ``ssh`` (client, error classes, retries), ``ssh_config`` (what a ``device.ssh_config`` file
may hold), ``agent`` (the device half: one standard-library file sent with every call), ``session``
(the protocol's host half), ``dispatch`` (the stage hook), ``pool`` (one stage per device),
``provision`` (check/setup), ``testing`` (a loopback sshd). Device-safe at import: ``agent``; the
host half imports only the standard library, edgeflow.core and, lazily, DVC and MLflow.
"""
