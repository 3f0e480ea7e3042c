"""Compose ``params.yaml`` from ``conf/`` exactly as DVC's Hydra integration does.

DVC (``dvc/utils/hydra.py``) composes, resolves interpolations and dumps with
``OmegaConf.to_yaml``; doing the same here makes ``edgeflow config compose`` byte-identical to what
``dvc exp run`` writes, so a test can check that the committed params.yaml is current.
"""

from __future__ import annotations

import os
from pathlib import Path

from edgeflow.core.errors import ConfigError
from edgeflow.core.optional import require


def compose_params(
    overrides: list[str] | None = None, conf_dir: str | os.PathLike[str] = "conf", config_name: str = "config"
) -> str:
    """The YAML text of the composed config (Hydra override syntax, as with ``dvc exp run -S``)."""
    require("hydra", "composing params.yaml")
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    conf_dir = Path(conf_dir).resolve()
    if not (conf_dir / f"{config_name}.yaml").is_file():
        raise ConfigError(f"{conf_dir}/{config_name}.yaml not found; run from the repo root")
    try:
        with initialize_config_dir(str(conf_dir), version_base=None):
            cfg = compose(config_name=config_name, overrides=list(overrides or []))
        OmegaConf.resolve(cfg)
    except (HydraException, OmegaConfBaseException) as exc:
        raise ConfigError(_one_line(str(exc))) from exc
    return OmegaConf.to_yaml(cfg)


def _one_line(msg: str) -> str:
    """Hydra's multi-line messages ("Could not find 'task/x' … Available options: …") as one line."""
    lines = [ln.strip() for ln in msg.splitlines() if ln.strip()]
    if not lines:
        return "invalid configuration"
    head = lines[0].rstrip(".")
    if any("Available options" in ln for ln in lines):
        i = next(i for i, ln in enumerate(lines) if "Available options" in ln)
        opts = []
        for ln in lines[i + 1 :]:
            if ln.startswith("Config search path"):
                break
            opts.append(ln)
        return f"{head}; {lines[i].rstrip(':').lower()}: {', '.join(opts)}"
    if head.startswith("Could not override"):
        section = head.split("'")[1].split(".")[0] if "'" in head else ""
        return f"{head}: no such key in conf/; see the valid keys with 'edgeflow config show {section}'"
    return head + (f": {lines[1]}" if len(lines) > 1 else "")


def write_params(path: str | os.PathLike[str] = "params.yaml", overrides: list[str] | None = None) -> Path:
    """Compose and write ``params.yaml`` atomically; returns its path."""
    text = compose_params(overrides)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path
