"""The run config: YAML round trip, unknown keys and wrong types named, precedence of sources."""

from __future__ import annotations

from dataclasses import fields, replace
from pathlib import Path

import pytest
import yaml

from prism.core.errors import InputError
from prism.cli.train import build_config
from prism.train.config import LossConfig, LossWeights, TrainConfig, from_dict, load_yaml, merge, save_yaml
from prism.train.presets import PRESETS, preset_config


def _write(path: Path, data) -> Path:
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


def test_yaml_round_trip_gives_back_the_same_config(tmp_path: Path):
    config = preset_config("prism")
    config = replace(
        config,
        data=replace(config.data, manifest="m.json", size=256, flip=True, val_manifest="v.json"),
        optim=replace(config.optim, lr=3e-4, betas=(0.8, 0.99), max_steps=7),
        loss=replace(config.loss, supervised_weight=0.5, edge_loss="joint"),
        run=replace(config.run, seed=11, image_every=50),
    ).validate()
    save_yaml(config, tmp_path / "config.yaml")
    again = from_dict(load_yaml(tmp_path / "config.yaml"), str(tmp_path / "config.yaml"))
    assert again == config
    assert again.model.depth_maps == ("lum",) and again.optim.betas == (0.8, 0.99)  # lists back to tuples


def test_every_preset_is_a_valid_config():
    for name in PRESETS:
        config = preset_config(name).validate()
        assert config.run.preset == name


def test_unknown_key_names_the_file_and_the_key(tmp_path: Path):
    path = _write(tmp_path / "cfg.yaml", {"optim": {"lrr": 0.1}})
    with pytest.raises(InputError, match=r"cfg\.yaml: unknown key optim\.lrr; expected one of .*lr"):
        merge(TrainConfig(), load_yaml(path), source=str(path))
    path = _write(tmp_path / "sections.yaml", {"training": {"lr": 0.1}})
    with pytest.raises(InputError, match=r"sections\.yaml: unknown section 'training'"):
        build_config(Path("m.json"), "dl", path, {})


@pytest.mark.parametrize("section, key, value, expected", [
    ("optim", "lr", "fast", "expected a number"),
    ("optim", "epochs", True, "expected a number"),
    ("data", "flip", 1, "expected true or false"),
    ("run", "device", ["cpu"], "expected a string"),
    ("model", "depth_maps", 3, "expected a list"),
])
def test_a_wrong_type_is_named(tmp_path: Path, section, key, value, expected):
    path = _write(tmp_path / "cfg.yaml", {section: {key: value}})
    with pytest.raises(InputError, match=rf"cfg\.yaml: .*{key}: {expected}"):
        build_config(Path("m.json"), "dl", path, {})


def test_values_outside_their_choices_are_rejected(tmp_path: Path):
    for data, message in [({"loss": {"edge_loss": "both"}}, "edge_loss must be none, stage3 or joint"),
                          ({"model": {"depth_maps": ["depth"]}}, "unknown map 'depth'"),
                          ({"data": {"size": 300}}, "multiple of 32"), ({"data": {"size": 32}}, "at least 64"),
                          ({"run": {"image_every": 0}}, "image_every must be >= 1")]:
        with pytest.raises(InputError, match=message):
            build_config(Path("m.json"), "dl", _write(tmp_path / "c.yaml", data), {})


def test_yaml_numbers_for_string_fields_are_read_as_strings(tmp_path: Path):
    config = build_config(Path("m.json"), "dl", _write(tmp_path / "c.yaml", "run:\n  stage: 2\n"), {})
    assert config.run.stage == "2"


def test_options_override_yaml_which_overrides_the_preset(tmp_path: Path):
    path = _write(tmp_path / "c.yaml", {"model": {"depth_maps": ["edge"]}, "optim": {"lr": 0.01, "epochs": 3}})
    config = build_config(Path("m.json"), "dlpe", path, {"optim": {"lr": 0.5, "batch_size": None}})
    assert config.model.depth_maps == ("edge",)  # YAML over the preset's lum
    assert config.model.pose_maps == ("edge",)  # the preset's, untouched by the YAML
    assert config.optim.lr == 0.5  # the option over the YAML
    assert config.optim.epochs == 3  # the YAML's; no option given
    assert config.optim.batch_size == 12  # an option left at None changes nothing
    assert config.data.manifest == "m.json" and config.run.preset == "dlpe"


def test_unknown_preset_is_a_clear_error():
    with pytest.raises(InputError, match=r"--preset: unknown preset 'dlxx'; expected one of baseline"):
        build_config(Path("m.json"), "dlxx", None, {})


def test_missing_or_broken_yaml_names_the_file(tmp_path: Path):
    with pytest.raises(InputError, match=r"nope\.yaml: config file not found"):
        load_yaml(tmp_path / "nope.yaml")
    with pytest.raises(InputError, match=r"bad\.yaml: not valid YAML"):
        load_yaml(_write(tmp_path / "bad.yaml", "optim: {lr: [1, 2\n"))


def test_loss_weights_are_the_loss_sections_first_keys_written_once():
    assert [f.name for f in fields(LossConfig)][:4] == [f.name for f in fields(LossWeights)]
    assert LossConfig().weights == LossWeights() and LossWeights().smoothness == 1e-3
    tuned = LossConfig(smoothness=0.1, edge=2.0, automask=False)
    assert tuned.weights == LossWeights(smoothness=0.1, edge=2.0) and type(tuned.weights) is LossWeights
