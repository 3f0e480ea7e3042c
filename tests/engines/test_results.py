"""engine.json and layers.json as typed results: exact round trips on the published reference
engines, a folder's manifest check, one-line errors naming the file and the key."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from edgeflow.core.errors import DataError
from edgeflow.engines.layers import LAYERS_JSON, LayersReport
from edgeflow.engines.manifest import ENGINE_MANIFEST, EngineManifest, read_engine

REFERENCE = Path(__file__).resolve().parents[2] / "results" / "reference"
# Real build-engine outputs (one folder per precision), published with the repository.
ENGINES = sorted(
    p for r in ("reference-small", "reference-cpu") for p in (REFERENCE / r / "build-engine").iterdir()
)


def _id(p: Path) -> str:
    return f"{p.parents[1].name}-{p.name}"


def test_the_reference_engines_are_there() -> None:
    assert len(ENGINES) == 8 and all((p / ENGINE_MANIFEST).is_file() for p in ENGINES)


@pytest.mark.parametrize("folder", ENGINES, ids=_id)
def test_engine_json_round_trips_exactly(folder: Path) -> None:
    data = json.loads((folder / ENGINE_MANIFEST).read_text())
    res = EngineManifest.from_json(copy.deepcopy(data), str(folder / ENGINE_MANIFEST))
    assert res.to_json() == data
    assert res.precision == folder.name and res.backend_reason
    # a float engine's calibration is null in the file and comes back so
    assert (res.calibration_sha256 is None) == (folder.name != "int8")


@pytest.mark.parametrize("folder", ENGINES, ids=_id)
def test_layers_json_round_trips_exactly(folder: Path) -> None:
    data = json.loads((folder / LAYERS_JSON).read_text())
    res = LayersReport.from_json(copy.deepcopy(data), str(folder / LAYERS_JSON))
    assert res.to_json() == data
    assert res.as_run.layers_total == data["runtime"]["layers_total"]
    assert (res.int8_reverted is not None) == (folder.name == "int8")


def test_read_engine_checks_the_model_file(tmp_path) -> None:
    data = json.loads((ENGINES[0] / ENGINE_MANIFEST).read_text())
    (tmp_path / ENGINE_MANIFEST).write_text(json.dumps(data))
    with pytest.raises(DataError, match="model file named by engine.json is missing"):
        read_engine(tmp_path)
    for name in (data["model_file"], data["weights_file"]):
        (tmp_path / name).write_bytes(b"\0")
    assert read_engine(tmp_path).to_json() == data


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.pop("inputs"), "e.json: missing keys inputs"),
        (lambda d: d.update(schema=2), "e.json: schema 2 but this edgeflow reads 1"),
        (lambda d: d.update(backend="onnx"), "e.json: unknown backend 'onnx'"),
        (lambda d: d.update(model_bytes="1"), "e.json: 'model_bytes' is str, not int"),
        (lambda d: d.update(outputs=["action"]), "e.json: 'outputs' must be a list of objects"),
    ],
)
def test_bad_engine_json_is_one_line_naming_file_and_key(edit, message) -> None:
    data = json.loads((ENGINES[0] / ENGINE_MANIFEST).read_text())
    edit(data)
    with pytest.raises(DataError) as exc:
        EngineManifest.from_json(data, "e.json")
    assert message in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.pop("graph"), "l.json: no 'graph'"),
        (lambda d: d["runtime"].pop("layers_total"), "l.json: runtime: no 'layers_total'"),
        (lambda d: d["matrix"]["components"].update(heads=1), "l.json: matrix: 'components.heads' is not"),
        (lambda d: d["int8_reverted"].pop("reverted_layers"), "l.json: int8_reverted: no 'reverted_layers'"),
        (lambda d: d.update(runtime_layers=[1]), "l.json: 'runtime_layers' must be a list of objects"),
    ],
)
def test_bad_layers_json_is_one_line_naming_file_and_key(edit, message) -> None:
    int8 = next(p for p in ENGINES if p.name == "int8")
    data = json.loads((int8 / LAYERS_JSON).read_text())
    edit(data)
    with pytest.raises(DataError) as exc:
        LayersReport.from_json(data, "l.json")
    assert message in str(exc.value) and "\n" not in str(exc.value)
