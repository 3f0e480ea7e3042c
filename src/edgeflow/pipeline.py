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
``edgeflow stages`` prints the table (:func:`stage_rows`).
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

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


# --- `edgeflow stages`: the table as a person reads it ----------------------------------------------


@dataclass(frozen=True)
class StageRow:
    """One line of ``edgeflow stages``."""

    # DVC stage name (without matrix item).
    stage: str
    # Its module (``python -m <module>``).
    module: str
    # Whether its config reads ``device`` (then it runs on the device when device.kind is remote).
    device_bound: bool
    # The params.yaml sections its Config reads, in field order.
    reads: tuple[str, ...]
    # dvc.yaml's matrix (key -> items), empty when it has none; None when dvc.yaml was not read.
    matrix: dict[str, list[Any]] | None


def stage_rows(dvc_stages: dict[str, Any] | None = None) -> list[StageRow]:
    """The stage table in dvc.yaml's order (stages dvc.yaml lacks last), with each stage's module,
    device-boundness, the sections its config reads and, given dvc.yaml's ``stages``, its matrix."""
    order = [s for s in (dvc_stages or {}) if s in STAGES] + [
        s for s in STAGES if s not in (dvc_stages or {})
    ]
    rows = []
    for name in order:
        cfg = stage_config_class(name)
        matrix = None
        if dvc_stages is not None:
            m = (dvc_stages.get(name) or {}).get("matrix") or {}
            matrix = {str(k): list(v) if isinstance(v, list) else [v] for k, v in m.items()}
        rows.append(
            StageRow(
                stage=name,
                module=STAGES[name],
                device_bound=reads_device(cfg),
                reads=tuple(f.name for f in dataclasses.fields(cfg)),
                matrix=matrix,
            )
        )
    return rows


def read_dvc_stages(path: str | Path) -> dict[str, Any]:
    """``stages:`` of the dvc.yaml at ``path`` (plain YAML: ``${}`` left as written)."""
    import yaml

    from edgeflow.core.errors import ConfigError

    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or {}
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read it ({exc.strerror}); give --dvc-yaml PATH") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    stages = data.get("stages") if isinstance(data, dict) else None
    if not isinstance(stages, dict):
        raise ConfigError(f"{path}: has no 'stages:' mapping; is it a dvc.yaml?")
    return stages


def _matrix_text(matrix: dict[str, list[Any]] | None) -> str:
    if matrix is None:
        return "?"
    return "; ".join(f"{k}: {' '.join(map(str, v))}" for k, v in matrix.items())


def format_rows(rows: list[StageRow]) -> str:
    """The rows as an aligned text table."""
    head = ("stage", "module", "device", "reads", "matrix")
    body = [
        (r.stage, r.module, "yes" if r.device_bound else "no", " ".join(r.reads), _matrix_text(r.matrix))
        for r in rows
    ]
    widths = [max(len(line[i]) for line in [head, *body]) for i in range(len(head))]
    return "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip() for line in [head, *body]
    )


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "stages",
        help="list the pipeline's stages: module, device-bound, params sections read, matrix items",
        description="The stage table (edgeflow.pipeline.STAGES): each DVC stage's module (what "
        "dvc.yaml runs as `python -m`), whether it is device-bound (its config reads `device`), the "
        "params.yaml sections its Config reads (= its dvc.yaml `params:`) and its dvc.yaml matrix "
        "items. Stages are listed in dvc.yaml's order.",
    )
    p.add_argument(
        "--dvc-yaml",
        default=None,
        help="dvc.yaml to read the order and matrix items from (default: ./dvc.yaml; "
        "when it is absent the matrix column shows '?')",
    )
    p.add_argument("--json", action="store_true", help="print the rows as JSON instead of a table")
    p.set_defaults(func=_stages_command)


def _stages_command(args: Any) -> int:
    import json
    import sys

    dvc_stages = None
    if args.dvc_yaml is not None or Path("dvc.yaml").is_file():
        dvc_stages = read_dvc_stages(args.dvc_yaml or "dvc.yaml")
    rows = stage_rows(dvc_stages)
    if args.json:
        print(json.dumps([dataclasses.asdict(r) for r in rows], indent=2))
    else:
        print(format_rows(rows))
    if dvc_stages is None:
        print("(no ./dvc.yaml: matrix items not shown; give --dvc-yaml PATH)", file=sys.stderr)
    else:
        extra = sorted(set(dvc_stages) - set(STAGES))
        if extra:
            print(f"dvc.yaml stages without a module: {', '.join(extra)}", file=sys.stderr)
    return 0
