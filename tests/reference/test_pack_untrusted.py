"""A pack that comes back from another machine is untrusted: ``unpack`` (and so ``adopt``) refuses
unknown files, processor steps that are not LeRobot registry names, hostile ``pack.json`` fields and a
decompression bomb, each with one line and nothing written."""

from __future__ import annotations

import contextlib
import json
import time
import tracemalloc
import zlib
from pathlib import Path

import numpy as np
import pytest

from edgeflow.core.errors import DataError
from edgeflow.reference.pack import pack, unpack
from edgeflow.reference.slices import join, split

STATE = "policy_preprocessor_step_3_normalizer_processor.safetensors"
POST_STATE = "policy_postprocessor_step_0_unnormalizer_processor.safetensors"


def _preprocessor() -> dict:
    return {
        "name": "policy_preprocessor",
        "steps": [
            {"registry_name": "rename_observations_processor", "config": {"rename_map": {}}},
            {"registry_name": "to_batch_processor", "config": {}},
            {"registry_name": "device_processor", "config": {"device": "cpu", "float_dtype": None}},
            {"registry_name": "normalizer_processor", "config": {"eps": 1e-8}, "state_file": STATE},
        ],
    }


def _postprocessor() -> dict:
    return {
        "name": "policy_postprocessor",
        "steps": [
            {"registry_name": "unnormalizer_processor", "config": {"eps": 1e-8}, "state_file": POST_STATE},
            {"registry_name": "device_processor", "config": {"device": "cpu", "float_dtype": None}},
        ],
    }


def small_pretrained(folder: Path) -> Path:
    """A pretrained_model folder in LeRobot's layout (tiny tensors; not loadable as a policy)."""
    from safetensors.numpy import save_file

    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    save_file(
        {
            "model.w": rng.standard_normal((8, 4)).astype(np.float32),
            "model.b": rng.standard_normal(4).astype(np.float32),
            "model.vae_encoder.w": rng.standard_normal(3).astype(np.float32),
            "model.steps": np.arange(3, dtype=np.int64),
        },
        str(folder / "model.safetensors"),
    )
    (folder / "config.json").write_text(json.dumps({"type": "act", "use_vae": True}))
    (folder / "policy_preprocessor.json").write_text(json.dumps(_preprocessor()))
    (folder / "policy_postprocessor.json").write_text(json.dumps(_postprocessor()))
    for state in (STATE, POST_STATE):
        save_file({"action.mean": np.zeros(4, np.float32)}, str(folder / state))
    return folder


def repack(parts: Path, name: str, change) -> None:
    """Join the parts, let ``change(folder)`` edit the packed folder, split it again in place (what a
    hostile machine could send back: a consistent slices manifest over edited contents)."""
    work = parts.parent / f"work-{name}"
    folder = join(parts, work / name, name=name)
    change(folder)
    for p in parts.glob(f"{name}.part*"):
        p.unlink()
    split(folder, parts)


def edit_json(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


@pytest.fixture
def parts(tmp_path) -> Path:
    out = tmp_path / "parts"
    pack(small_pretrained(tmp_path / "pm"), out, "act")
    return out


def test_a_clean_small_pack_unpacks(parts, tmp_path):
    from safetensors.numpy import load_file

    dest = unpack(parts, tmp_path / "dest", "act")
    assert sorted(load_file(str(dest / "model.safetensors"))) == ["model.b", "model.steps", "model.w"]
    assert json.loads((dest / "config.json").read_text())["use_vae"] is False


def _step(i: int, entry: dict):
    def change(folder: Path) -> None:
        edit_json(folder / "files" / "policy_preprocessor.json", lambda d: d["steps"].__setitem__(i, entry))

    return change


def _add_file(name: str, text: str = "import os\n"):
    def change(folder: Path) -> None:
        (folder / "files" / name).write_text(text)

    return change


def _config_type(kind: str):
    def change(folder: Path) -> None:
        edit_json(folder / "files" / "config.json", lambda d: d.__setitem__("type", kind))

    return change


def _subdir(folder: Path) -> None:
    (folder / "files" / "nested").mkdir()
    (folder / "files" / "nested" / "config.json").write_text("{}")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (_add_file("sitecustomize.py"), "'sitecustomize.py' is not a file of a pretrained_model folder"),
        (_add_file("evil.safetensors"), "'evil.safetensors' is not a file of a pretrained_model folder"),
        (_subdir, "nested: not a plain file"),
        (
            _step(1, {"registry_name": "tokenizer_processor", "config": {}}),
            "registry_name 'tokenizer_processor'",
        ),
        (_step(1, {"registry_name": 7, "config": {}}), "registry_name 7"),
        (
            _step(1, {"registry_name": "to_batch_processor", "class": "os.system", "config": {}}),
            "class 'os.system'",
        ),
        (
            _step(
                3,
                {"registry_name": "normalizer_processor", "config": {}, "state_file": "../../x.safetensors"},
            ),
            "state_file '../../x.safetensors' is not a state file of this folder",
        ),
        (_step(1, {"registry_name": "to_batch_processor", "config": "x"}), "'config' is not an object"),
        (_config_type("pi0"), "policy type 'pi0'"),
    ],
    ids=[
        "unknown-file",
        "unknown-safetensors",
        "subfolder",
        "unknown-step",
        "step-name-not-a-string",
        "class-beside-a-registry-name",
        "state-file-outside",
        "config-not-an-object",
        "unknown-policy-type",
    ],
)
def test_unpack_refuses_files_and_steps_a_pretrained_model_does_not_hold(parts, tmp_path, change, message):
    repack(parts, "act", change)
    with pytest.raises(DataError, match="refusing the pack") as err:
        unpack(parts, tmp_path / "dest", "act")
    assert message in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "dest").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".dest.tmp-")]


def _meta(field: str, value):
    def change(folder: Path) -> None:
        edit_json(folder / "pack.json", lambda d: d.__setitem__(field, value))

    return change


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (_meta("format", 1.0), "pack format 1.0"),
        (_meta("n_float_values", "4"), "n_float_values is '4'"),
        (_meta("n_float_values", -1), "n_float_values is -1"),
        (_meta("n_float_values", True), "n_float_values is True"),
        (
            _meta("float_tensors", [["model.w", [8, -4]], ["model.b", [-1]]]),
            "not [name, shape of non-negative",
        ),
        (
            _meta("float_tensors", [["model.w", [8, 4]]]),
            "float_tensors hold 32 values, n_float_values says 36",
        ),
        (
            _meta("float_tensors", [["model.w", [2**31, 2**31]], ["model.b", [4]]]),
            "values, n_float_values says 36",
        ),
        (_meta("float_tensors", {"model.w": [8, 4]}), "float_tensors is"),
        (_meta("other_tensors", "model.steps"), "other_tensors is 'model.steps'"),
        (_meta("other_tensors", []), "holds ['model.steps'], its pack.json lists []"),
        (_meta("source_sha256", "../x"), "source_sha256 is '../x'"),
        (_meta("name", "diffusion"), "a pack of 'diffusion', not of 'act'"),
        (_meta("dtype", "float16"), "dtype is 'float16'"),
    ],
    ids=[
        "format-float",
        "count-string",
        "count-negative",
        "count-bool",
        "negative-shape",
        "shapes-short",
        "shapes-huge",
        "tensors-not-a-list",
        "others-not-a-list",
        "others-mismatch",
        "sha-not-hex",
        "other-name",
        "dtype",
    ],
)
def test_unpack_checks_every_field_of_the_packs_manifest(parts, tmp_path, change, message):
    repack(parts, "act", change)
    with pytest.raises(DataError) as err:
        unpack(parts, tmp_path / "dest", "act")
    assert message in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "dest").exists()


def test_a_processor_step_naming_a_class_is_refused_before_it_can_run(tmp_path):
    """LeRobot instantiates whatever "class" a processor step names: a pack whose preprocessor names
    subprocess.Popen would run its command at the next load of the adopted policy."""
    from tests.reference.test_reference_tools import _tiny_act

    parts = tmp_path / "parts"
    pack(_tiny_act(tmp_path / "ck", 24, 32), parts, "act")
    marker = tmp_path / "pwned"
    hostile = {"class": "subprocess.Popen", "config": {"args": ["touch", str(marker)]}}
    repack(parts, "act", _step(1, hostile))
    refused = None
    try:
        dest = unpack(parts, tmp_path / "dest", "act")
    except DataError as exc:
        refused = exc
    else:  # what the next load of the adopted policy does (export, eval): LeRobot's processor loader
        from edgeflow.export.checkpoint import load_checkpoint

        with contextlib.suppress(Exception):  # Popen is no processor step: the load fails after it ran
            load_checkpoint(dest, allow_unverified=True)
        time.sleep(0.5)  # the Popen child
    assert not marker.exists(), "the pack's processor step ran a command on the host"
    assert refused is not None and "class 'subprocess.Popen'" in str(refused)
    assert not (tmp_path / "dest").exists()


def test_a_decompression_bomb_is_refused_within_its_declared_size(parts, tmp_path):
    """A plane that inflates far beyond the declared value count stops at that count (bounded memory)."""
    bomb_bytes = 256 * 2**20

    def change(folder: Path) -> None:
        (folder / "hi.zlib").write_bytes(zlib.compress(bytes(bomb_bytes), 9))  # ~250 kB

    repack(parts, "act", change)
    tracemalloc.start()
    try:
        with pytest.raises(DataError, match="inflates to more than 36 bytes, pack.json declares 36") as err:
            unpack(parts, tmp_path / "dest", "act")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert "\n" not in str(err.value)
    assert peak < 32 * 2**20, f"unpack held {peak / 2**20:.0f} MiB for a 36-value pack"
    assert not (tmp_path / "dest").exists()


def test_a_declared_size_the_compressed_plane_cannot_hold_is_refused_before_inflating(parts, tmp_path):
    def change(folder: Path) -> None:
        edit_json(
            folder / "pack.json",
            lambda d: d.update(n_float_values=2**30, float_tensors=[["model.w", [2**30]]], other_tensors=[]),
        )
        (folder / "other.safetensors").unlink()

    repack(parts, "act", change)
    with pytest.raises(DataError, match=r"compressed bytes cannot hold the 1073741824 values"):
        unpack(parts, tmp_path / "dest", "act")


def _manifest_for(blob: bytes, name: str, **extra) -> dict:
    import hashlib

    h = hashlib.sha256(blob).hexdigest()
    return {"name": name, "parts": 1, "bytes": len(blob), "sha256": h, "part_sha256": [h], **extra}


def test_join_refuses_a_manifest_naming_parts_outside_its_folder_or_of_the_wrong_types(tmp_path):
    """join's manifest comes back from another machine: its name must be a plain folder name (a
    ``../outside/evil`` read parts outside the folder), its counts and hashes of the right types."""
    import io
    import tarfile

    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        info = tarfile.TarInfo("secret.txt")
        info.size = 6
        tar.addfile(info, io.BytesIO(b"secret"))
    blob = buf.getvalue()
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "evil.part000").write_bytes(blob)
    parts = tmp_path / "parts"
    parts.mkdir()
    (parts / "x.slices.json").write_text(json.dumps(_manifest_for(blob, "../outside/evil")))
    with pytest.raises(DataError, match="name '../outside/evil' is not a plain folder name"):
        join(parts, tmp_path / "dest")
    assert not (tmp_path / "dest").exists()
    for manifest, message in [
        ({**_manifest_for(blob, "x"), "parts": "3"}, "parts '3' is not a count"),
        ({**_manifest_for(blob, "x"), "parts": True}, "parts True is not a count"),
        ({**_manifest_for(blob, "x"), "part_sha256": "ab"}, "part_sha256 is not a list of 1"),
        ([1, 2], "a JSON list, expected an object"),
    ]:
        (parts / "x.slices.json").write_text(json.dumps(manifest))
        with pytest.raises(DataError, match=message):
            join(parts, tmp_path / "dest")


def test_join_refuses_an_archive_the_data_filter_rejects_and_leaves_no_staging_folder(tmp_path):
    import io
    import tarfile

    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        info = tarfile.TarInfo("../escape.txt")
        info.size = 2
        tar.addfile(info, io.BytesIO(b"hi"))
    blob = buf.getvalue()
    parts = tmp_path / "parts"
    parts.mkdir()
    (parts / "x.part000").write_bytes(blob)
    (parts / "x.slices.json").write_text(json.dumps(_manifest_for(blob, "x")))
    with pytest.raises(DataError, match="the joined archive is refused"):
        join(parts, tmp_path / "out" / "dest")
    assert not (tmp_path / "escape.txt").exists() and not (tmp_path / "out" / "escape.txt").exists()
    assert list((tmp_path / "out").iterdir()) == [], "a .tmp-* staging folder was left behind"


def test_join_takes_the_newest_of_two_leases_by_step_not_by_name(tmp_path):
    """Two leases' parts side by side: 10000 is newer than 9000 (names compare numbers as numbers), and
    a manifest's recorded step decides over folder names."""
    parts = tmp_path / "parts"
    for step in (9000, 10000):
        src = tmp_path / f"src-{step}" / "act"
        src.mkdir(parents=True)
        (src / "step.txt").write_text(str(step))
        split(src, parts / f"lease-{step}")
    assert (join(parts, tmp_path / "d1", name="act") / "step.txt").read_text() == "10000"
    later = tmp_path / "later"
    for folder, step in (("a-second", 12000), ("b-first", 11000)):
        src = tmp_path / f"src-{step}" / "act"
        src.mkdir(parents=True)
        (src / "step.txt").write_text(str(step))
        split(src, later / folder, step=step)
    assert (join(later, tmp_path / "d2", name="act") / "step.txt").read_text() == "12000"
