import pytest
import torch

from chadet_core.errors import CheckpointError
from chadet_core.inference.weights import (
    load_pose_weights,
    load_training_checkpoint,
    load_weights,
    read_weights_metadata,
    save_pose_weights,
    save_training_checkpoint,
    save_weights,
)
from chadet_core.model import Chadet, ChadetConfig, PoseNet


def test_weights_round_trip_with_config_and_info(tmp_path):
    torch.manual_seed(0)
    model = Chadet(ChadetConfig.for_domain("indoor"))
    path = tmp_path / "w.safetensors"
    save_weights(path, model, {"steps": 3})
    loaded = load_weights(path)
    assert loaded.config == model.config
    assert read_weights_metadata(path)["info"] == {"steps": 3}
    for (k, a), (_, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), k


def test_a_weights_file_stores_its_network_name_format_and_every_config_field(tmp_path):
    import json

    from safetensors import safe_open

    path = tmp_path / "w.safetensors"
    save_weights(path, Chadet(ChadetConfig.paper("outdoor", drop_path=0.2)))
    with safe_open(str(path), framework="pt") as f:
        metadata = f.metadata()
    assert metadata["format"] == "chadet-weights-v3" and metadata["network"] == "chadet-paper"
    assert json.loads(metadata["config"]) == ChadetConfig.paper("outdoor").to_dict()
    assert read_weights_metadata(path)["network"] == "chadet-paper"


def _v2_file(path, config: dict, model: Chadet) -> None:
    import json

    from safetensors.torch import save_file

    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(path),
              metadata={"format": "chadet-weights-v2", "config": json.dumps(config), "info": "{}"})


def test_a_v2_file_is_converted_on_loading_with_its_retired_fields_and_the_then_defaults(tmp_path):
    torch.manual_seed(0)
    model = Chadet(ChadetConfig.for_domain("indoor"))
    stored = {**model.config.to_dict(), "normalization": "batch", "stage_fuse": "conv"}
    del stored["drop_path"]                 # older v2 files did not store it: the default of the day held
    _v2_file(tmp_path / "v2.safetensors", stored, model)
    loaded = load_weights(tmp_path / "v2.safetensors")
    assert loaded.config == model.config
    assert read_weights_metadata(tmp_path / "v2.safetensors")["format"] == "chadet-weights-v2"
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), loaded.state_dict().values()))


def test_a_v2_file_of_a_retired_network_variant_is_refused_in_one_line_naming_the_variant(tmp_path):
    model = Chadet()
    _v2_file(tmp_path / "wide.safetensors", {**model.config.to_dict(), "full_resolution_width": 24,
                                             "candidate_selection": True}, model)
    with pytest.raises(CheckpointError) as error:
        load_weights(tmp_path / "wide.safetensors")
    message = str(error.value)
    assert "\n" not in message and "wide.safetensors: chadet-weights-v2" in message
    assert "full_resolution_width=24, candidate_selection=True" in message


def test_a_v3_file_missing_a_config_field_is_refused(tmp_path):
    import json

    from safetensors.torch import save_file

    model = Chadet()
    config = model.config.to_dict()
    del config["pull_push_planes"]
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(tmp_path / "w.safetensors"),
              metadata={"format": "chadet-weights-v3", "config": json.dumps(config), "info": "{}"})
    with pytest.raises(CheckpointError, match=r"w.safetensors: stored chadet-weights-v3 config is invalid.*missing "
                                              r"fields \['pull_push_planes'\]"):
        load_weights(tmp_path / "w.safetensors")


def test_weights_of_the_unnormalised_releases_are_refused_with_what_to_do(tmp_path):
    import json

    from safetensors.torch import save_file

    model = Chadet()
    path = tmp_path / "release3.safetensors"
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(path),
              metadata={"format": "chadet-weights-v1", "config": json.dumps(model.config.to_dict()), "info": "{}"})
    with pytest.raises(CheckpointError, match=r"release3.safetensors: weights of CHADET-Viz releases 1-3.*retrain"):
        load_weights(path)
    save_weights(tmp_path / "new.safetensors", model)
    assert load_weights(tmp_path / "new.safetensors").config == model.config


def test_weights_never_overwrite_unless_asked(tmp_path):
    path = tmp_path / "w.safetensors"
    save_weights(path, Chadet())
    before = path.read_bytes()
    with pytest.raises(FileExistsError):
        save_weights(path, Chadet())
    assert path.read_bytes() == before
    save_weights(path, Chadet(), overwrite=True)
    assert not list(tmp_path.glob(".*tmp"))


def test_loading_errors_name_the_file_and_the_mismatch(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        load_weights(tmp_path / "missing.safetensors")
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a safetensors file at all")
    with pytest.raises(CheckpointError, match="junk.safetensors"):
        load_weights(junk)
    # Weights of a wider model under a default config: a shape mismatch, named.
    import json

    from safetensors.torch import save_file
    wide = Chadet(ChadetConfig(channels=(32, 64, 128, 256)))
    bad = tmp_path / "bad.safetensors"
    save_file({k: v.contiguous() for k, v in wide.state_dict().items()}, str(bad),
              metadata={"format": "chadet-weights-v2", "config": json.dumps(ChadetConfig().to_dict())})
    with pytest.raises(CheckpointError, match="shape mismatch"):
        load_weights(bad)
    with pytest.raises(CheckpointError, match="pose-network"):
        load_pose_weights(bad)


def test_pose_weights_and_training_checkpoint_round_trip(tmp_path):
    net = PoseNet()
    save_pose_weights(tmp_path / "p.safetensors", net)
    loaded = load_pose_weights(tmp_path / "p.safetensors")
    # Stored in float16, loaded in float32.
    assert all(b.dtype == torch.float32 and torch.equal(a.half().float(), b)
               for a, b in zip(net.state_dict().values(), loaded.state_dict().values()))
    save_training_checkpoint(tmp_path / "c.pt", {"step": 7, "rng": torch.get_rng_state()})
    assert load_training_checkpoint(tmp_path / "c.pt")["step"] == 7
    (tmp_path / "t.pt").write_bytes(b"\x00" * 10)
    with pytest.raises(CheckpointError, match="t.pt"):
        load_training_checkpoint(tmp_path / "t.pt")


def test_atomic_write_gives_normal_permissions_and_cleans_up_on_failure(tmp_path):
    import os

    from chadet_core.atomic import atomic_write

    from safetensors.torch import save_file

    target = tmp_path / "a.txt"
    atomic_write(target, lambda tmp: open(tmp, "w").write("x"))
    mask = os.umask(0)
    os.umask(mask)
    assert (target.stat().st_mode & 0o777) == 0o666 & ~mask
    # A writer that gives the file its own mode (safetensors writes 0600) does not decide it.
    atomic_write(tmp_path / "w.safetensors", lambda tmp: save_file({"a": torch.zeros(2)}, tmp))
    assert ((tmp_path / "w.safetensors").stat().st_mode & 0o777) == 0o666 & ~mask
    (tmp_path / "w.safetensors").unlink()

    def broken(tmp):
        open(tmp, "w").write("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_write(tmp_path / "b.txt", broken)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


class _CreatesAFile:
    """Unpickling this would create a file: what a hostile checkpoint could do."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_a_tampered_training_checkpoint_is_refused_without_running_its_code(tmp_path):
    from chadet_core.inference.weights import load_training_checkpoint

    victim = tmp_path / "pwned.txt"
    path = tmp_path / "checkpoint.pt"
    torch.save({"step": 3, "model": {}, "payload": _CreatesAFile(victim)}, path)
    with pytest.raises(CheckpointError, match=r"checkpoint.pt: refused: .*could run code"):
        load_training_checkpoint(path)
    assert not victim.exists()
    path.write_bytes(path.read_bytes()[:40])
    with pytest.raises(CheckpointError, match="checkpoint.pt: cannot read training checkpoint"):
        load_training_checkpoint(path)

