"""Trained policies and built engines as MLflow models, and the recommended engine in the Model Registry.

A stage's model folder (``train@act``'s ``pretrained_model/``, every ``build-engine@<precision>``
folder) is logged as an MLflow *LoggedModel* of the stage's run: its files as the model's artifacts,
plus an ``MLmodel`` file whose flavor (``edgeflow_engine`` / ``lerobot_policy``) says what it is. The
folder stays what edgeflow loads (``load_engine_policy`` / LeRobot's ``from_pretrained``); MLflow only
stores and versions it. Each model is tagged with ``edgeflow.digest``, a hash of its files (without
the stage's bookkeeping: manifest, metrics, run id), so the model behind a folder on disk is found
again by content.

The ``report`` stage registers the engine it recommends (:func:`register_engine`) under a registered
model name with tags (precision, backend, fidelity, latency, success) and moves an alias
(``@recommended``) to it; ``edgeflow deploy --engine models:/<name>@<alias>`` or ``…/<version>``
downloads it back (:func:`resolve_model_uri`, host side: mlflow is needed only there).

``EDGEFLOW_LOG_MODELS=0`` keeps model files out of the MLflow store (the DVC cache has them anyway).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from edgeflow.core.artifacts import MANIFEST, file_hashes, read_json, write_json
from edgeflow.core.errors import ConfigError, DataError

log = logging.getLogger(__name__)

# Files of a stage folder that are bookkeeping, not part of the model.
BOOKKEEPING = ("manifest.json", "metrics.json", "headline.json", "mlflow_run.json")
DIGEST_TAG = "edgeflow.digest"
# Overrides where downloaded registered versions are cached (default ~/.cache/edgeflow/models).
MODEL_CACHE_ENV = "EDGEFLOW_MODEL_CACHE"
ENGINE_FLAVOR = "edgeflow_engine"
POLICY_FLAVOR = "lerobot_policy"


@dataclass(frozen=True)
class ModelSpec:
    """Which folder of a stage's output is a model, and what kind."""

    # Folder relative to the stage's output folder ("." for the whole folder).
    subdir: str
    # "engine" or "policy".
    kind: str


# DVC stage name (no matrix item) -> its model folder.
STAGE_MODELS: dict[str, ModelSpec] = {
    "train": ModelSpec("pretrained_model", "policy"),
    "build-engine": ModelSpec(".", "engine"),
}


def models_enabled() -> bool:
    return os.environ.get("EDGEFLOW_LOG_MODELS", "1") not in ("0", "false", "off")


def model_digest(folder: str | os.PathLike[str]) -> str:
    """A content hash of a model folder's files, bookkeeping excluded (32 hex characters)."""
    h = hashlib.sha256()
    for rel, digest in sorted(file_hashes(folder, exclude=(*BOOKKEEPING, "MLmodel")).items()):
        h.update(f"{rel}\0{digest}\n".encode())
    return h.hexdigest()[:32]


def _model_description(folder: Path, kind: str) -> tuple[str, dict[str, Any], dict[str, str]]:
    """(flavor, flavor metadata, tags) read from the folder's own description file."""
    if kind == "engine":
        meta = json.loads((folder / "engine.json").read_text(encoding="utf-8"))
        flavor = {
            "backend": meta.get("backend"),
            "precision": meta.get("precision"),
            "model_file": meta.get("model_file") or meta.get("engine_file"),
            "inputs": [i.get("name") for i in meta.get("inputs", [])],
            "outputs": [o.get("name") for o in meta.get("outputs", [])],
            "loader": "edgeflow.engines.load_engine_policy",
        }
        tags = {"precision": str(meta.get("precision")), "backend": str(meta.get("backend"))}
        return ENGINE_FLAVOR, flavor, tags
    meta = json.loads((folder / "config.json").read_text(encoding="utf-8"))
    flavor = {
        "policy_type": meta.get("type"),
        "chunk_size": meta.get("chunk_size") or meta.get("horizon"),
        "n_action_steps": meta.get("n_action_steps"),
        "loader": "edgeflow.training.policy.load_torch_policy",
    }
    return POLICY_FLAVOR, flavor, {"policy_type": str(meta.get("type"))}


def _mlmodel(flavor: str, meta: Mapping[str, Any], run_id: str | None, model_id: str) -> str:
    from mlflow.models import Model

    m = Model(run_id=run_id, model_id=model_id, artifact_path=None)
    m.add_flavor(flavor, **{k: v for k, v in meta.items() if v is not None})
    with tempfile.TemporaryDirectory() as tmp:
        m.save(Path(tmp) / "MLmodel")
        return (Path(tmp) / "MLmodel").read_text(encoding="utf-8")


def log_model_folder(
    folder: str | os.PathLike[str],
    *,
    kind: str,
    name: str,
    run_id: str | None,
    experiment_id: str | None = None,
    extra_tags: Mapping[str, str] | None = None,
) -> str:
    """Log ``folder`` as an MLflow LoggedModel (output of run ``run_id``); returns its model id."""
    import mlflow
    from mlflow.entities import LoggedModelOutput, LoggedModelStatus

    folder = Path(folder)
    client = mlflow.MlflowClient()
    flavor, meta, tags = _model_description(folder, kind)
    tags = {**tags, DIGEST_TAG: model_digest(folder), "edgeflow.kind": kind, **(extra_tags or {})}
    if experiment_id is None and run_id is not None:
        experiment_id = client.get_run(run_id).info.experiment_id
    model = mlflow.initialize_logged_model(
        name=name,
        source_run_id=run_id,
        tags=tags,
        model_type=f"edgeflow-{kind}",
        experiment_id=experiment_id,
    )
    try:
        with tempfile.TemporaryDirectory() as tmp:
            staged = Path(tmp) / "model"
            shutil.copytree(folder, staged, ignore=shutil.ignore_patterns(*BOOKKEEPING))
            (staged / "MLmodel").write_text(_mlmodel(flavor, meta, run_id, model.model_id), encoding="utf-8")
            client.log_model_artifacts(model.model_id, str(staged))
        if run_id is not None:
            client.log_outputs(run_id, models=[LoggedModelOutput(model.model_id, step=0)])
    except Exception:
        client.finalize_logged_model(model.model_id, LoggedModelStatus.FAILED)
        raise
    client.finalize_logged_model(model.model_id, LoggedModelStatus.READY)
    log.info("logged the %s as MLflow model %s (%s)", kind, model.model_id, name)
    return model.model_id


def log_stage_models(tracker: Any, stage: str, out_dir: str | os.PathLike[str]) -> str | None:
    """Log the model folder of ``stage``'s output (see :data:`STAGE_MODELS`) to the stage's MLflow run.

    ``tracker`` is the stage's :class:`edgeflow.tracking.StageRun`; nothing happens when tracking is
    off, the stage has no model folder, or ``EDGEFLOW_LOG_MODELS=0``. Returns the model id.
    """
    base, _, item = stage.partition("@")
    spec = STAGE_MODELS.get(base)
    if spec is None or tracker.run_id is None or not models_enabled():
        return None
    folder = Path(out_dir) / spec.subdir
    if not folder.is_dir():
        return None
    if spec.kind == "engine" and not (folder / "engine.json").is_file():
        return None  # a precision this CPU cannot run: unsupported.json, no model to log
    name = f"{spec.kind}-{item}" if item else spec.kind
    model_id = log_model_folder(folder, kind=spec.kind, name=name, run_id=tracker.run_id)
    tracker.set_tags({"edgeflow.model_id": model_id})
    return model_id


def find_logged_model(digest: str, experiment_id: str) -> Any | None:
    """The newest READY LoggedModel of ``experiment_id`` whose files hash to ``digest``."""
    import mlflow
    from mlflow.entities import LoggedModelStatus

    models = mlflow.MlflowClient().search_logged_models(
        experiment_ids=[experiment_id],
        filter_string=f"tags.`{DIGEST_TAG}` = '{digest}'",
        order_by=[{"field_name": "creation_time", "ascending": False}],
    )
    ready = [m for m in models if LoggedModelStatus(m.status) == LoggedModelStatus.READY]
    return ready[0] if ready else None


def register_engine(
    folder: str | os.PathLike[str],
    *,
    registered_name: str,
    alias: str | None,
    tags: Mapping[str, str],
    run_id: str | None,
    experiment_id: str,
) -> Any:
    """Register the engine in ``folder`` as a version of ``registered_name`` and point ``alias`` at it.

    The version is found by content: if the engine's LoggedModel (logged by its ``build-engine`` run)
    is already a version of the name, that version gets the new tags; otherwise a new version is made
    from it. An engine that no run logged (tracking was off when it was built) is logged first, as a
    model of run ``run_id``. Returns the ModelVersion.
    """
    import mlflow

    client = mlflow.MlflowClient()
    digest = model_digest(folder)
    model = find_logged_model(digest, experiment_id)
    if model is None:
        log.info("engine %s is not an MLflow model yet: logging it with run %s", folder, run_id)
        model_id = log_model_folder(
            folder,
            kind="engine",
            name=f"engine-{Path(folder).name}",
            run_id=run_id,
            experiment_id=experiment_id,
        )
    else:
        model_id = model.model_id
    try:
        client.get_registered_model(registered_name)
    except Exception:
        client.create_registered_model(
            registered_name,
            description="Engines edgeflow's report recommended; the alias marks the current one.",
        )
    existing = client.search_model_versions(f"name = '{registered_name}'")
    version = next((v for v in existing if (v.tags or {}).get(DIGEST_TAG) == digest), None)
    if version is None:
        version = mlflow.register_model(f"models:/{model_id}", registered_name, tags={DIGEST_TAG: digest})
    for k, v in tags.items():
        client.set_model_version_tag(registered_name, version.version, k, str(v))
    if alias:
        client.set_registered_model_alias(registered_name, alias, version.version)
    log.info(
        "registered %s as %s version %s%s",
        folder,
        registered_name,
        version.version,
        f" (@{alias})" if alias else "",
    )
    return client.get_model_version(registered_name, version.version)


def is_model_uri(text: str) -> bool:
    return str(text).startswith("models:/")


@dataclass(frozen=True)
class ResolvedModel:
    """What a ``models:/`` URI resolved to: the registered model version and its local folder."""

    # The URI as given (models:/<name>/<version> or models:/<name>@<alias>).
    uri: str
    # Registered model name and the version the URI resolved to (an alias resolves to one version).
    name: str
    version: str
    # The alias the URI named, None for a version URI.
    alias: str | None
    # The version's content digest tag (edgeflow.digest), None if it has none.
    digest: str | None
    # The local folder with the model's files (the download cache).
    folder: Path

    def record(self) -> dict[str, Any]:
        """The JSON-able record (``deploy.json``'s ``registered_model``), without the folder."""
        return {
            "uri": self.uri,
            "name": self.name,
            "version": self.version,
            "alias": self.alias,
            "digest": self.digest,
        }


def model_cache_dir() -> Path:
    """Where downloaded versions are kept: ``$EDGEFLOW_MODEL_CACHE``, else ``~/.cache/edgeflow/models``."""
    return Path(os.environ.get(MODEL_CACHE_ENV) or Path.home() / ".cache" / "edgeflow" / "models")


def cache_folder(root: Path, tracking_uri: str, name: str, version: str, digest: str | None) -> Path:
    """Where a downloaded version is kept under ``root``: ``<key>/<name>/<version>``, the key a hash of
    the store it came from and of the version's digest, so another store's (another clone's, or a
    recreated store's) "version 1" is never taken for this one's."""
    key = hashlib.sha256(f"{tracking_uri}\0{digest or ''}".encode()).hexdigest()[:16]
    return root / key / name / version


def verify_cached_model(folder: Path, what: str, expected: str | None) -> None:
    """Check a cached download again (it may have been changed since): its files against the
    version's digest tag and the manifest written at download; one line naming the changed file."""
    from edgeflow.core.integrity import IntegrityError

    recorded: dict[str, Any] = {}
    if (folder / MANIFEST).is_file():
        try:
            recorded = read_json(folder / MANIFEST).get("files", {}) or {}
        except (ValueError, AttributeError):
            recorded = {}
    actual = file_hashes(folder, exclude=[MANIFEST])
    changed = sorted(f for f in set(recorded) | set(actual) if recorded.get(f) != actual.get(f))
    if expected and model_digest(folder) != expected and not changed:
        changed = sorted(actual) or ["."]
    if changed:
        raise IntegrityError(
            f"{folder / changed[0]}: the cached download of {what} was changed since it was "
            f"downloaded ({len(changed)} file(s) differ from its {DIGEST_TAG}); delete {folder} and "
            "fetch it again"
        )


def resolve_model_uri(uri: str, cache_dir: str | os.PathLike[str] | None = None) -> Path:
    """The local folder of the model behind ``models:/<name>/<version>`` or ``models:/<name>@<alias>``
    (:func:`resolve_registered_model`'s ``folder``)."""
    return resolve_registered_model(uri, cache_dir).folder


def resolve_registered_model(uri: str, cache_dir: str | os.PathLike[str] | None = None) -> ResolvedModel:
    """Download the model behind ``models:/<name>/<version>`` or ``models:/<name>@<alias>`` (host side).

    Returns the version it resolved to and a local folder holding the model's files (the engine folder
    as ``build-engine`` wrote it, plus ``MLmodel`` and a ``manifest.json`` of the files as downloaded),
    cached under ``cache_dir`` (default :func:`model_cache_dir`) by store, name, version and digest
    (:func:`cache_folder`): a cached one is reused after its files are checked again
    (:func:`verify_cached_model`); a new one is downloaded aside, checked against its digest tag and
    renamed into place.
    """
    from edgeflow.core.optional import require

    require("mlflow", f"resolving {uri}")
    import mlflow

    from edgeflow.tracking.run import default_tracking_uri, open_store

    open_store()  # a copied or moved clone reads its own mlartifacts/

    body = uri[len("models:/") :]
    if "@" in body:
        name, alias = body.split("@", 1)
        version = None
    elif "/" in body:
        name, version = body.rsplit("/", 1)
        alias = None
    else:
        raise ConfigError(f"{uri}: expected models:/<name>/<version> or models:/<name>@<alias>")
    if not name or not (alias or version):
        raise ConfigError(f"{uri}: expected models:/<name>/<version> or models:/<name>@<alias>")
    client = mlflow.MlflowClient(tracking_uri=default_tracking_uri())
    try:
        mv = (
            client.get_model_version_by_alias(name, alias)
            if alias
            else client.get_model_version(name, version)
        )
    except Exception as exc:
        known = ", ".join(sorted(m.name for m in client.search_registered_models())) or "none"
        raise DataError(
            f"{uri}: no such registered model version in {default_tracking_uri()} "
            f"({type(exc).__name__}); registered models: {known} (dvc repro report registers one)"
        ) from exc
    root = Path(cache_dir) if cache_dir else model_cache_dir()
    expected = (mv.tags or {}).get(DIGEST_TAG)
    dest = cache_folder(root, default_tracking_uri(), name, str(mv.version), expected)
    resolved = ResolvedModel(
        uri=uri, name=name, version=str(mv.version), alias=alias, digest=expected, folder=dest
    )
    if (dest / "MLmodel").is_file():
        verify_cached_model(dest, f"models:/{name}/{mv.version}", expected)
        return resolved
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{mv.version}-", dir=dest.parent))
    try:
        mlflow.artifacts.download_artifacts(
            artifact_uri=f"models:/{name}/{mv.version}",
            dst_path=str(tmp),
            tracking_uri=default_tracking_uri(),
        )
        if not (tmp / "MLmodel").is_file():
            raise DataError(f"{uri}: version {mv.version} has no MLmodel file; it is not an edgeflow model")
        if expected and model_digest(tmp) != expected:
            raise DataError(
                f"{uri}: the downloaded files of version {mv.version} do not match its {DIGEST_TAG} tag; "
                "the artifact store is corrupt or was changed: register the engine again (dvc repro report)"
            )
        # A manifest of the files as downloaded (and checked against the digest): every later load of
        # the folder (deploy, the device it is sent to) checks all of them, engine.json included.
        write_json(
            tmp / MANIFEST,
            {
                "stage": "registered model",
                "source": f"models:/{name}/{mv.version}",
                "tracking_uri": default_tracking_uri(),
                DIGEST_TAG: expected,
                "files": file_hashes(tmp, exclude=[MANIFEST]),
            },
        )
        os.replace(tmp, dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    log.info("%s -> version %s, %s", uri, mv.version, dest)
    return resolved
