"""conf/camera/*.yaml is where the pipeline's camera settings live; CameraConfig's typed defaults must
be the same values, so a camera built outside the pipeline behaves like the pipeline's."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml

from edgeflow.core.config import from_dict
from edgeflow.params.compose import compose_params
from edgeflow.sensing.config import CameraConfig

REPO = Path(__file__).resolve().parents[2]
OPTIONS = sorted(p.stem for p in (REPO / "conf" / "camera").glob("*.yaml"))


@pytest.mark.parametrize("option", OPTIONS)
def test_each_camera_option_is_the_dataclass_defaults_with_its_backend(option):
    section = yaml.safe_load(compose_params([f"camera={option}"], conf_dir=REPO / "conf"))["camera"]
    assert list(section) == [f.name for f in dataclasses.fields(CameraConfig)], (
        "conf/camera and CameraConfig list different fields (or in another order)"
    )
    assert section["backend"] == option
    assert from_dict(CameraConfig, section, "camera") == CameraConfig(backend=option), (
        f"conf/camera/{option}.yaml and edgeflow.sensing.config.CameraConfig's defaults differ"
    )
