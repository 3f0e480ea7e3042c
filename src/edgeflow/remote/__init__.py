"""Device-bound stages on a remote device over SSH (the system OpenSSH client).

With ``device=jetson`` (or any ``device.kind: ssh`` with ``device.host`` an alias from
``~/.ssh/config``), a device-bound stage run by ``dvc repro`` sends its inputs to the device, runs the
same stage code there with the same resolved params, streams the device's log with a ``[device] ``
prefix, brings the outputs back, verifies them against the device's manifest (sha256) and promotes
them atomically: DVC sees an ordinary local stage. Transient SSH failures are retried with backoff and
resumed; nothing partial ever lands in ``artifacts/``.

    edgeflow device check --host jetson      # what the device has
    edgeflow device setup --host jetson --wheelhouse .venv-device/wheelhouse   # or --online
    dvc exp run -S device=jetson             # (or compose params with device=jetson)

Modules: ``config`` (the ``device`` section), ``ssh`` (client, error classes, retries), ``agent``
(the device half: one standard-library file sent with every call), ``session`` (the protocol's host
half), ``dispatch`` (the stage hook), ``provision`` (check/setup), ``testing`` (a loopback sshd).
Device-safe at import: ``config`` and ``agent``; the host half imports only the standard library,
edgeflow.core and, lazily, DVC and MLflow.
"""
