"""Presets load by name, overrides reach any field, mistakes are one-line ConfigErrors."""

import json

import pytest

from gelfusion.config import (
    DEFAULT_SIZE,
    SIZES,
    ExperimentConfig,
    available_presets,
    from_dict,
    load_config,
    load_preset,
    save_config,
    to_dict,
)
from gelfusion.errors import ConfigError

PAPER_VARIANTS = {
    "gelfusion",
    "vision_only",
    "no_dynamic",
    "concat_fusion",
    "self_attention",
    "long_horizon_3",
    "long_horizon_4",
    "tactile_resnet34",
    "tactile_vit",
}


def test_every_paper_variant_is_a_preset():
    assert set(available_presets()) == PAPER_VARIANTS


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("name", sorted(PAPER_VARIANTS))
def test_every_preset_resolves_at_both_sizes(name, size):
    config = load_preset(name, size)
    assert (config.preset, config.size) == (name, size)
    assert config.description


def test_variants_differ_only_in_what_the_paper_changes():
    full = to_dict(load_preset("gelfusion", "small").policy)
    long4 = to_dict(load_preset("long_horizon_4", "small").policy)
    changed = {k for k in full if full[k] != long4[k]}
    assert changed == {"tactile_obs_steps", "use_dynamic"}


def test_paper_size_matches_the_paper():
    p = load_preset("gelfusion", "paper").policy
    assert p.camera_shape == (224, 224) and p.tactile_shape == (224, 224)
    assert p.vision.model_name == "vit_base_patch16_clip_224.openai" and p.vision.pretrained
    assert p.unet.down_dims == (256, 512, 1024) and p.unet.kernel_size == 5
    assert (p.diffusion.num_train_timesteps, p.diffusion.num_inference_steps) == (50, 16)
    t = load_preset("gelfusion", "paper").train
    assert (t.lr, t.vision_lr, t.betas, t.weight_decay) == (3e-4, 3e-5, (0.95, 0.999), 1e-6)


def test_override_reaches_nested_fields_with_yaml_values():
    config = load_preset(
        "gelfusion",
        "small",
        ["policy.unet.down_dims=[32,64,128]", "train.lr=1e-4", "train.grad_clip=null"],
    )
    assert config.policy.unet.down_dims == (32, 64, 128)
    assert config.train.lr == 1e-4 and config.train.grad_clip is None


def test_unknown_field_error_names_it_and_lists_valid_fields():
    with pytest.raises(ConfigError, match=r"policy\.unet\.down_dimz.*valid fields: down_dims") as e:
        load_preset("gelfusion", "small", ["policy.unet.down_dimz=[1]"])
    assert "\n" not in str(e.value)


def test_bad_value_error_shows_field_and_value():
    with pytest.raises(ConfigError, match=r"type='gated'.*cross_attention"):
        load_preset("gelfusion", "small", ["policy.fusion.type=gated"])
    with pytest.raises(ConfigError, match=r"train\.lr='fast' must be a number"):
        load_preset("gelfusion", "small", ["train.lr=fast"])


def test_inconsistent_values_are_rejected():
    with pytest.raises(ConfigError, match="use_dynamic needs tactile_obs_steps >= 2"):
        load_preset("gelfusion", "small", ["policy.tactile_obs_steps=1"])
    with pytest.raises(ConfigError, match="action_horizon=10 must be divisible"):
        load_preset("gelfusion", "small", ["policy.action_horizon=10"])


def test_unknown_preset_lists_available_names():
    with pytest.raises(ConfigError, match="unknown preset 'gelfusoin'; available: concat_fusion"):
        load_preset("gelfusoin", "small")


def test_malformed_override_is_a_config_error():
    with pytest.raises(ConfigError, match="section.field=value"):
        load_preset("gelfusion", "small", ["train.lr"])


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_resolved_config_round_trips_through_a_file(tmp_path, suffix):
    config = load_preset("tactile_vit", "small", ["train.max_steps=10"])
    save_config(config, tmp_path / f"run{suffix}")
    assert load_config(tmp_path / f"run{suffix}") == config
    assert from_dict(json.loads(json.dumps(to_dict(config)))) == config


def test_defaults_alone_are_a_valid_config():
    assert from_dict({}) == ExperimentConfig()


def test_unknown_field_in_a_file_names_the_file_and_lists_the_valid_fields(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("train:\n  learning_rate: 0.1\n")
    with pytest.raises(ConfigError) as e:
        load_config(path)
    message = str(e.value)
    assert message.startswith(str(path)) and "unknown field 'train.learning_rate'" in message
    assert "valid fields: lr, vision_lr, betas" in message and "\n" not in message


def test_a_bad_value_names_the_expected_type():
    with pytest.raises(
        ConfigError, match=r"policy\.camera_shape=\[1, 2, 3\] must be a list of 2 integers"
    ):
        load_preset("gelfusion", "small", ["policy.camera_shape=[1,2,3]"])
    with pytest.raises(ConfigError, match=r"train\.grad_clip='x' must be a number or null"):
        load_preset("gelfusion", "small", ["train.grad_clip=x"])


def test_overrides_apply_on_top_of_a_saved_config(tmp_path):
    save_config(load_preset("gelfusion", "small"), tmp_path / "config.yaml")
    config = load_config(tmp_path / "config.yaml", ["train.lr=1e-5"])
    assert config.train.lr == 1e-5 and config.policy.camera_shape == (96, 96)


def test_one_size_table_gives_the_image_shapes_of_presets_and_of_the_simulation():
    from gelfusion.sim.env import SimConfig

    for size, shapes in SIZES.items():
        policy = load_preset("gelfusion", size).policy
        assert (policy.camera_shape, policy.tactile_shape) == (
            shapes.camera_shape,
            shapes.tactile_shape,
        )
        sim = SimConfig.for_size(size)
        assert (sim.camera_size, sim.gel_size) == (shapes.camera_shape, shapes.tactile_shape)
    assert load_preset().size == DEFAULT_SIZE == ExperimentConfig().size


def test_a_top_level_that_is_not_a_mapping_is_one_line(tmp_path):
    path = tmp_path / "run.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="must be a mapping of fields"):
        load_config(path)


def test_to_dict_of_a_config_equals_to_dict_of_it_saved_and_read_back(tmp_path):
    config = load_preset("gelfusion", "small")
    save_config(config, tmp_path / "config.yaml")
    assert to_dict(load_config(tmp_path / "config.yaml")) == to_dict(config)
    assert to_dict(config)["policy"]["camera_shape"] == [96, 96]  # lists, as YAML/JSON give


def test_a_task_recipe_sits_between_the_size_base_and_the_variant():
    """`task=`: the recipe's fields arrive (chip picking's squeeze channel and schedule), the
    variant still changes what it changes, and an override still wins over both."""
    plain = load_preset("gelfusion", "small")
    chip = load_preset("gelfusion", "small", task="chip_pick")
    assert (plain.policy.gripper_mode, plain.policy.gripper_symlog) == ("absolute", 0.0)
    assert (chip.policy.gripper_mode, chip.policy.gripper_symlog) == ("relative", 0.0005)
    assert chip.train.epochs == 12 != plain.train.epochs and chip.task == "chip_pick"
    vision = load_preset("vision_only", "small", task="chip_pick")
    assert vision.policy.fusion.type == "none" and vision.policy.gripper_symlog == 0.0005
    assert load_preset("gelfusion", "small", ["train.epochs=3"], task="chip_pick").train.epochs == 3
    # a task without a recipe, or the paper size: the base alone
    assert to_dict(load_preset("gelfusion", "small", task="wipe").policy) == to_dict(plain.policy)
    paper = load_preset("gelfusion", "paper", task="chip_pick")
    assert paper.policy.gripper_mode == "absolute" and paper.train.epochs == 50
    # insertion: absolute poses for every variant at the small size, UMI's relative elsewhere
    assert plain.policy.action_mode == "relative"
    for variant in ("gelfusion", "vision_only", "tactile_vit"):
        assert load_preset(variant, "small", task="insertion").policy.action_mode == "absolute"
    assert load_preset("gelfusion", "paper", task="insertion").policy.action_mode == "relative"


def test_task_recipe_pretraining_defaults_and_errors(tmp_path, monkeypatch):
    import gelfusion.config as config

    assert config.recipe_pretrain("chip_pick", "small") == {"epochs": 16}
    assert config.recipe_pretrain("insertion", "small") == {
        "epochs": 16,
        "noise": 0.01,
        "noise_phases": "free_space",
        "balance_phases": True,
    }
    assert config.recipe_pretrain("wipe", "small") == {}
    with pytest.raises(ConfigError, match="task='peeling'"):
        load_preset("gelfusion", "small", task="peeling")
    (tmp_path / "tasks").mkdir()
    for name in ("base_small.yaml", "gelfusion.yaml"):
        (tmp_path / name).write_text((config.PRESET_DIR / name).read_text())
    monkeypatch.setattr(config, "PRESET_DIR", tmp_path)
    bad = tmp_path / "tasks" / "wipe_small.yaml"
    bad.write_text("pretrain:\n  epochs: 0\n")
    with pytest.raises(ConfigError, match=r"wipe_small.yaml: pretrain.epochs=0"):
        config.recipe_pretrain("wipe", "small")
    for line, expected in (
        ("noise: 0.5", r"pretrain.noise=0.5 must be a std in \[0, 0.05\] m"),
        ("noise_phases: grasp", "pretrain.noise_phases='grasp' must be all or free_space"),
        ("balance_phases: 1", "pretrain.balance_phases=1 must be true or false"),
    ):
        bad.write_text(f"pretrain:\n  {line}\n")
        with pytest.raises(ConfigError, match=expected):
            config.recipe_pretrain("wipe", "small")
    bad.write_text("pretrain:\n  lr: 0.1\n")
    with pytest.raises(ConfigError, match=r"wipe_small.yaml: pretrain must be a mapping of"):
        config.recipe_pretrain("wipe", "small")
    bad.write_text("policy:\n  gripper_mood: relative\n")
    with pytest.raises(ConfigError, match="gripper_mood"):
        load_preset("gelfusion", "small", task="wipe")


def test_train_task_flag_merges_the_recipe_and_flags_still_win(tmp_path):
    import argparse

    from gelfusion.commands import train as command

    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    base = ["--data", str(tmp_path / "s.zarr"), "--out", str(tmp_path / "run")]
    cfg = command.resolve_config(parser.parse_args(["--task", "chip_pick", *base]))
    assert (cfg.task, cfg.policy.gripper_symlog, cfg.train.epochs) == ("chip_pick", 0.0005, 12)
    cfg = command.resolve_config(parser.parse_args(["--task", "chip_pick", "--epochs", "2", *base]))
    assert cfg.train.epochs == 2
    assert command.resolve_config(parser.parse_args(base)).policy.gripper_mode == "absolute"
