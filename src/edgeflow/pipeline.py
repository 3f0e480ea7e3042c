"""The stage table: every DVC stage, its module and its config, found by one convention.

A stage ``<name>`` of area ``<area>`` lives in ``edgeflow.<area>.stages.<name_with_underscores>``
(``export-onnx`` → ``edgeflow.export.stages.export_onnx``), and that module has

- ``STAGE``: the DVC stage name (matrix item excluded);
- ``Config``: its typed stage config, one field per ``params.yaml`` section it reads;
- ``run(cfg, args)``: its body (which calls ``edgeflow.stage.run_stage``);
- ``main()``: the entry point ``dvc.yaml`` runs as ``python -m <module> [item]``.

The table is read from the package's files, so a new stage is its module plus its ``dvc.yaml`` block.
Tests check that ``dvc.yaml``, this table and ``DEVELOPING.md``'s stage map agree, that each stage's
``params:`` are exactly its config's sections, and that its ``deps`` cover the code it imports.
A stage is device-bound (DESIGN.md "Host side and device side") when its config reads ``device``.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType

from edgeflow.stage import reads_device

_PKG = Path(__file__).resolve().parent


def _discover() -> dict[str, str]:
    found: dict[str, str] = {}
    for f in sorted(_PKG.glob("*/stages/*.py")):
        if f.name == "__init__.py":
            continue
        name = f.stem.replace("_", "-")
        module = f"edgeflow.{f.parent.parent.name}.stages.{f.stem}"
        if name in found:  # two areas cannot both own a stage
            raise RuntimeError(f"stage {name!r} is defined twice: {found[name]} and {module}")
        found[name] = module
    return found


# DVC stage name (without matrix item) → the module that is its home.
STAGES: dict[str, str] = _discover()


def stage_module(stage: str) -> ModuleType:
    """The module of DVC stage ``stage`` (``build-engine@int8`` → ``edgeflow.engines.stages.build_engine``)."""
    name = stage.split("@")[0]
    if name not in STAGES:
        raise KeyError(f"no stage {name!r}; stages: {', '.join(STAGES)}")
    return importlib.import_module(STAGES[name])


def stage_config_class(stage: str) -> type:
    """The config class of DVC stage ``stage`` (``build-engine@int8`` → ``build-engine``)."""
    return stage_module(stage).Config


def device_stages() -> frozenset[str]:
    """The device-bound stages (with a remote ``device`` they run there: ``edgeflow.remote.dispatch``)."""
    return frozenset(s for s in STAGES if reads_device(stage_config_class(s)))
