"""GelFusionPolicy behaviour: every preset trains and predicts, the API contract, checkpoints."""

import pytest
import torch
from conftest import TINY, lowdim_of, make_policy, synthetic_batch

from gelfusion import geometry
from gelfusion.config import available_presets
from gelfusion.errors import CheckpointError, ConfigError, ObservationError
from gelfusion.models.normalizer import symlog
from gelfusion.models.policy import GelFusionPolicy
from gelfusion.schema import CAMERA, EEF_POS, EEF_ROT, GEL_LEFT, GEL_RIGHT
from gelfusion.tactile import dynamic_features


@pytest.mark.parametrize("preset", available_presets())
def test_every_small_preset_computes_a_loss_and_predicts_actions(preset):
    policy = make_policy(preset, "small")
    batch = synthetic_batch(policy.config, 1)
    policy.train()
    loss, info = policy.compute_loss(batch)
    loss.backward()
    assert torch.isfinite(loss) and loss.item() > 0
    assert all(p.grad is not None for p in policy.unet.parameters())
    policy.eval()
    action = policy.predict_action(batch["obs"], seed=0, num_inference_steps=1)
    assert action.shape == (1, 16, 10) and torch.isfinite(action).all()


def test_predicted_rotations_are_valid_6d_rows():
    policy = make_policy("gelfusion", "small", TINY)
    action = policy.predict_action(synthetic_batch(policy.config, 3)["obs"], seed=1)
    rows = action[..., 3:9].reshape(3, 16, 2, 3)
    torch.testing.assert_close(rows.norm(dim=-1), torch.ones(3, 16, 2))
    torch.testing.assert_close((rows[..., 0, :] * rows[..., 1, :]).sum(-1), torch.zeros(3, 16))


def test_last_attention_weights_are_exposed_after_predict():
    policy = make_policy("gelfusion", "small", TINY)
    assert policy.last_attention_weights is None
    policy.predict_action(synthetic_batch(policy.config, 2)["obs"], seed=0, num_inference_steps=1)
    w = policy.last_attention_weights
    assert w.shape == (2, 3) and (w >= 0).all()
    torch.testing.assert_close(w.sum(-1), torch.ones(2))
    policy.reset()
    assert policy.last_attention_weights is None


def test_vision_only_has_no_tactile_parameters_and_ignores_tactile_input():
    policy = make_policy("vision_only", "small", TINY)
    assert not any("tactile" in name for name, _ in policy.named_parameters())
    obs = synthetic_batch(policy.config, 2)["obs"]
    a = policy.predict_action(obs, seed=3, num_inference_steps=2)
    noisy = {
        **obs,
        GEL_LEFT: torch.rand_like(obs[GEL_LEFT]),
        GEL_RIGHT: torch.rand_like(obs[GEL_RIGHT]),
    }
    assert torch.equal(a, policy.predict_action(noisy, seed=3, num_inference_steps=2))
    no_gel = {k: v for k, v in obs.items() if k not in (GEL_LEFT, GEL_RIGHT)}
    assert torch.equal(a, policy.predict_action(no_gel, seed=3, num_inference_steps=2))


def test_same_seed_same_actions_different_seed_different_actions():
    policy = make_policy("gelfusion", "small", TINY)
    obs = synthetic_batch(policy.config, 2)["obs"]
    a = policy.predict_action(obs, seed=7, num_inference_steps=4)
    assert torch.equal(a, policy.predict_action(obs, seed=7, num_inference_steps=4))
    assert not torch.allclose(a, policy.predict_action(obs, seed=8, num_inference_steps=4))


def test_drawn_chunks_share_one_encoding_and_one_draw_is_predict_actions():
    policy = make_policy("gelfusion", "small", TINY)
    obs = synthetic_batch(policy.config, 2)["obs"]
    one = policy.sample_actions(obs, 1, seed=7, num_inference_steps=4)
    assert one.shape == (2, 1, 16, 10)
    assert torch.equal(one[:, 0], policy.predict_action(obs, seed=7, num_inference_steps=4))
    many = policy.sample_actions(obs, 5, seed=7, num_inference_steps=4)
    assert many.shape == (2, 5, 16, 10)
    assert not torch.allclose(many[0, 0], many[0, 1])  # each draw its own noise
    # the first observation alone draws the same first 5 noises: its chunks are the batch's
    # first 5, so no chunk of the batch was conditioned on (or relative to) the other observation
    alone = policy.sample_actions(
        {k: v[:1] for k, v in obs.items()}, 5, seed=7, num_inference_steps=4
    )
    torch.testing.assert_close(alone[0], many[0], atol=1e-5, rtol=1e-4)
    assert not torch.allclose(many[0], many[1], atol=1e-3)
    with pytest.raises(ConfigError, match="num_samples=0"):
        policy.sample_actions(obs, 0)


def test_ddpm_scheduler_is_selectable_and_seeded():
    policy = make_policy("gelfusion", "small", [*TINY, "policy.diffusion.scheduler=ddpm"])
    obs = synthetic_batch(policy.config, 1)["obs"]
    assert torch.equal(policy.predict_action(obs, seed=2), policy.predict_action(obs, seed=2))


def test_save_then_load_gives_identical_predictions(tmp_path):
    policy = make_policy("gelfusion", "small", TINY)
    obs = synthetic_batch(policy.config, 2)["obs"]
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = GelFusionPolicy.from_pretrained(tmp_path / "ckpt")
    assert loaded.config == policy.config
    assert torch.equal(
        policy.predict_action(obs, seed=5, num_inference_steps=3),
        loaded.predict_action(obs, seed=5, num_inference_steps=3),
    )


def test_loading_a_checkpoint_of_another_architecture_fails_clearly(tmp_path):
    make_policy("gelfusion", "small", TINY).save_pretrained(tmp_path / "a")
    other = make_policy("vision_only", "small", TINY)
    other.save_pretrained(tmp_path / "b")
    (tmp_path / "b" / "config.json").write_text((tmp_path / "a" / "config.json").read_text())
    with pytest.raises(CheckpointError, match="model.safetensors"):
        GelFusionPolicy.from_pretrained(tmp_path / "b")
    with pytest.raises(CheckpointError, match="missing config.json"):
        GelFusionPolicy.from_pretrained(tmp_path / "nowhere")


def test_bad_observation_shape_names_the_key_and_both_shapes():
    policy = make_policy("gelfusion", "small", TINY)
    obs = synthetic_batch(policy.config, 2)["obs"]
    bad = {**obs, CAMERA: torch.rand(2, 2, 3, 64, 64)}
    with pytest.raises(
        ObservationError,
        match=r"'camera0_rgb': expected shape \(B, 2, 3, 32, 32\), got \(2, 2, 3, 64, 64\)",
    ):
        policy.predict_action(bad)


def test_missing_observation_key_is_named():
    policy = make_policy("gelfusion", "small", TINY)
    obs = synthetic_batch(policy.config, 2)["obs"]
    del obs[EEF_POS]
    with pytest.raises(ObservationError, match="lacks 'robot0_eef_pos'"):
        policy.predict_action(obs)


def test_unfitted_normaliser_is_refused():
    from gelfusion.config import load_preset

    policy = GelFusionPolicy(load_preset("gelfusion", "small", TINY).policy, load_pretrained=False)
    with pytest.raises(CheckpointError, match="never fitted"):
        policy.compute_loss(synthetic_batch(policy.config, 2))


GRIPPERS = {
    "absolute": ["policy.gripper_mode=absolute"],
    "relative": ["policy.gripper_mode=relative"],
    "symlog": ["policy.gripper_mode=relative", "policy.gripper_symlog=0.0005"],
}


ACTION_MODES = {
    "relative": ["policy.action_mode=relative"],
    "absolute": ["policy.action_mode=absolute"],
    "world_height": [
        "policy.action_mode=relative",
        "policy.action_height=absolute",
        "policy.position_symlog=0.005",
    ],
    "world_rotation": [
        "policy.action_mode=relative",
        "policy.action_rotation=absolute",
        "policy.position_symlog=0.005",
    ],
}


@pytest.mark.parametrize("gripper", list(GRIPPERS))
@pytest.mark.parametrize("mode", list(ACTION_MODES))
def test_action_representation_round_trips_to_real_units(mode, gripper):
    overrides = [*TINY, *ACTION_MODES[mode], *GRIPPERS[gripper]]
    policy = make_policy("gelfusion", "small", overrides)
    batch = synthetic_batch(policy.config, 4)
    _, reference = policy._poses(batch["obs"])
    model_space = policy.normalizer.normalize(
        "action", policy._actions_to_model(batch["action"], reference)
    )
    back = policy._actions_from_model(
        policy.normalizer.unnormalize("action", model_space), reference
    )
    torch.testing.assert_close(back, batch["action"], atol=1e-5, rtol=0)


def test_symlog_positions_round_trip_and_spend_the_unit_interval_on_small_moves():
    """position_symlog: the chunk's translation relative to the last pose is companded, so after
    fitting on chunks that cross 10 cm, a hold's 0.1 mm near zero spans several times more of
    [-1, 1] than with linear positions; the real-unit action comes back exactly."""
    rel = [*TINY, "policy.action_mode=relative"]
    linear = make_policy("gelfusion", "small", rel)
    companded = make_policy("gelfusion", "small", [*rel, "policy.position_symlog=0.005"])
    batch = synthetic_batch(linear.config, 8)
    pos = batch["obs"][EEF_POS][:, -1:]  # (B, 1, 3): the last observed TCP
    ramp = torch.linspace(0.0, 0.10, 16)[None, :, None] * torch.linspace(-1, 1, 8)[:, None, None]
    batch["action"][..., :3] = pos + ramp * torch.tensor([1.0, 0.5, 0.2])  # (B, 16, 3)
    batch["obs"][EEF_ROT][:] = 0.0  # the TCP frame is the world's: relative = displacement
    batch["action"][..., 3:9] = torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
    for policy in (linear, companded):
        policy.fit_normalizer(lowdim_of(batch))
    _, reference = linear._poses(batch["obs"])
    for policy in (linear, companded):
        model = policy.normalizer.normalize(
            "action", policy._actions_to_model(batch["action"], reference)
        )
        back = policy._actions_from_model(policy.normalizer.unnormalize("action", model), reference)
        torch.testing.assert_close(back, batch["action"], atol=1e-5, rtol=0)

    def normalized_x(policy, d):  # the model-space x of a displacement d (m) at chunk step 0
        action = batch["action"].clone()
        action[:, 0, 0] = pos[:, 0, 0] + d
        return policy.normalizer.normalize("action", policy._actions_to_model(action, reference))[
            0, 0, 0
        ]

    def resolution(policy):  # normalised units per 0.1 mm around a 0.5 mm correction
        return (normalized_x(policy, 0.0006) - normalized_x(policy, 0.0005)).item()

    assert resolution(companded) > 4 * resolution(linear) > 0
    with pytest.raises(ConfigError, match="position_symlog.*action_mode=relative"):
        make_policy(
            "gelfusion",
            "small",
            [*TINY, "policy.action_mode=absolute", "policy.position_symlog=0.005"],
        )
    with pytest.raises(ConfigError, match="position_symlog"):
        make_policy("gelfusion", "small", [*rel, "policy.position_symlog=-1"])


def test_world_height_keeps_the_carry_height_and_moves_xy_with_the_arm():
    """action_height=absolute: a chunk and its last observed pose moved together in x, y give the
    same model-space chunk; moved up 5 cm, only the model-space height changes, by the 5 cm
    (plain relative actions cannot tell the two apart). The xy shift is in world axes, whatever
    the TCP's yaw."""
    world = [*TINY, "policy.action_mode=relative", "policy.action_height=absolute"]
    policy = make_policy("gelfusion", "small", [*world, "policy.position_symlog=0.005"])
    plain = make_policy("gelfusion", "small", [*TINY, "policy.action_mode=relative"])
    batch = synthetic_batch(policy.config, 4)

    def model_space(p, obs, action):
        _, reference = p._poses(obs)
        return p._actions_to_model(action, reference)

    def moved(offset):
        obs = {**batch["obs"], EEF_POS: batch["obs"][EEF_POS] + torch.tensor(offset)}
        action = batch["action"].clone()
        action[..., :3] += torch.tensor(offset)
        return obs, action

    base = model_space(policy, batch["obs"], batch["action"])
    torch.testing.assert_close(model_space(policy, *moved([0.03, -0.02, 0.0])), base)
    lifted = model_space(policy, *moved([0.0, 0.0, 0.05]))
    torch.testing.assert_close(lifted[..., 2], base[..., 2] + 0.05)
    torch.testing.assert_close(lifted[..., :2], base[..., :2])
    torch.testing.assert_close(lifted[..., 3:], base[..., 3:])
    plain_base = model_space(plain, batch["obs"], batch["action"])
    torch.testing.assert_close(model_space(plain, *moved([0.0, 0.0, 0.05])), plain_base)
    # A turned TCP: the same world displacement, the same model-space xy.
    yawed = {**batch["obs"], EEF_ROT: batch["obs"][EEF_ROT] + torch.tensor([0.0, 0.0, 0.7])}
    _, reference = policy._poses(batch["obs"])
    shift = batch["action"][..., :2] - reference.pose[:, None, :2, 3]
    torch.testing.assert_close(
        model_space(policy, yawed, batch["action"])[..., :2], symlog(shift, 0.005)
    )
    with pytest.raises(ConfigError, match="action_height='absolute' needs action_mode=relative"):
        make_policy(
            "gelfusion",
            "small",
            [*TINY, "policy.action_mode=absolute", "policy.action_height=absolute"],
        )
    with pytest.raises(ConfigError, match="action_height='up' must be one of"):
        make_policy("gelfusion", "small", [*world[:-1], "policy.action_height=up"])


def test_world_rotation_keeps_the_orientation_a_task_holds_whatever_the_gripper_leans():
    """action_rotation=absolute: a chunk that holds the world orientation is the same model-space
    chunk whether the last observed TCP leans by 2 degrees or not (plain relative actions turn
    it, so a head that cannot see the lean cannot learn the turn back); decoded, the chunk keeps
    that world orientation and the translation the relative mode gives."""
    rel = [*TINY, "policy.action_mode=relative"]
    world = make_policy("gelfusion", "small", [*rel, "policy.action_rotation=absolute"])
    plain = make_policy("gelfusion", "small", rel)
    batch = synthetic_batch(world.config, 4)
    leaning = {**batch["obs"], EEF_ROT: batch["obs"][EEF_ROT] + torch.tensor([0.035, 0.0, 0.0])}

    def model_space(p, obs):
        _, reference = p._poses(obs)
        return p._actions_to_model(batch["action"], reference), reference

    upright, _ = model_space(world, batch["obs"])
    leant, reference = model_space(world, leaning)
    torch.testing.assert_close(leant[..., 3:9], upright[..., 3:9])
    assert not torch.allclose(leant[..., :3], upright[..., :3])  # the translation stays relative
    plain_upright, _ = model_space(plain, batch["obs"])
    plain_leant, plain_reference = model_space(plain, leaning)
    assert (plain_leant[..., 3:9] - plain_upright[..., 3:9]).abs().max() > 0.01
    decoded = world._actions_from_model(leant, reference)
    torch.testing.assert_close(decoded, plain._actions_from_model(plain_leant, plain_reference))
    R, _ = geometry.pose10_to_matrix(batch["action"])
    torch.testing.assert_close(decoded[..., 3:9], geometry.matrix_to_rot6d(R[..., :3, :3]))
    with pytest.raises(ConfigError, match="action_rotation='absolute' needs action_mode=relative"):
        make_policy(
            "gelfusion",
            "small",
            [*TINY, "policy.action_mode=absolute", "policy.action_rotation=absolute"],
        )


@pytest.mark.parametrize("proprio", [None, "absolute"])
def test_relative_actions_follow_a_lift_and_only_absolute_proprio_sees_it(proprio):
    """action_mode=relative: the condition and the predicted chunk move with the observed poses.
    Relative proprioception cannot tell the arm 5 cm higher (the same condition, the same chunk
    5 cm up); proprio_mode=absolute can (another condition: the height is in view)."""
    overrides = [*TINY, "policy.action_mode=relative"]
    if proprio:
        overrides.append(f"policy.proprio_mode={proprio}")
    policy = make_policy("gelfusion", "small", overrides)
    obs = synthetic_batch(policy.config, 2)["obs"]
    lifted = {**obs, EEF_POS: obs[EEF_POS] + torch.tensor([0.0, 0.0, 0.05])}
    cond, _, _ = policy.encode_observation(obs)
    cond_lifted, _, _ = policy.encode_observation(lifted)
    if proprio == "absolute":
        assert (cond - cond_lifted).abs().max() > 1e-3
    else:
        torch.testing.assert_close(cond, cond_lifted)
        a = policy.predict_action(obs, seed=0)
        b = policy.predict_action(lifted, seed=0)
        torch.testing.assert_close(b[..., :3], a[..., :3] + torch.tensor([0.0, 0.0, 0.05]))
    with pytest.raises(ConfigError, match="proprio_mode"):
        make_policy("gelfusion", "small", [*TINY, "policy.proprio_mode=world"])


def test_relative_gripper_actions_are_the_squeeze_past_the_measured_width():
    """gripper_mode=relative: the model's gripper channel is the command minus the last measured
    width (a grasp's squeeze), whatever the pose's mode; the pose channels do not change."""
    absolute = make_policy("gelfusion", "small", [*TINY, "policy.gripper_mode=absolute"])
    relative = make_policy("gelfusion", "small", [*TINY, "policy.gripper_mode=relative"])
    batch = synthetic_batch(absolute.config, 4)
    _, reference = relative._poses(batch["obs"])
    measured = batch["obs"]["robot0_gripper_width"][:, -1]  # (B, 1)
    a = absolute._actions_to_model(batch["action"], reference)
    r = relative._actions_to_model(batch["action"], reference)
    torch.testing.assert_close(r[..., :9], a[..., :9])
    torch.testing.assert_close(r[..., 9:], batch["action"][..., 9:] - measured[:, None])
    with pytest.raises(ConfigError, match="gripper_mode"):
        make_policy("gelfusion", "small", [*TINY, "policy.gripper_mode=delta"])


def test_symlog_gripper_spends_the_unit_interval_on_small_squeezes():
    """gripper_symlog: a squeeze within the scale keeps nearly its units, a wide opening is
    compressed logarithmically, so after fitting, 0.1 mm near a grasp's squeeze spans several
    times more of [-1, 1] than with the linear channel over the same data."""
    linear = make_policy("gelfusion", "small", [*TINY, *GRIPPERS["relative"]])
    symlog = make_policy("gelfusion", "small", [*TINY, *GRIPPERS["symlog"]])
    batch = synthetic_batch(linear.config, 8)
    measured = batch["obs"]["robot0_gripper_width"][:, -1:]  # (B, 1, 1)
    squeeze = torch.linspace(-0.034, 0.016, 16)  # a close from wide open .. a release
    batch["action"][..., 9] = (measured + squeeze[None, :, None]).squeeze(-1)
    for policy in (linear, symlog):
        policy.fit_normalizer(lowdim_of(batch))
    _, reference = linear._poses(batch["obs"])

    def normalized_gripper(policy, s):  # the model-space value of a squeeze s (m)
        action = batch["action"].clone()
        action[..., 9] = measured[:, :, 0] + s
        return policy.normalizer.normalize("action", policy._actions_to_model(action, reference))[
            0, 0, 9
        ]

    def resolution(policy):  # normalised units per 0.1 mm around a hold's squeeze of 0.8 mm
        return (normalized_gripper(policy, -0.0008) - normalized_gripper(policy, -0.0009)).item()

    assert resolution(symlog) > 4 * resolution(linear) > 0
    with pytest.raises(ConfigError, match="gripper_symlog"):
        make_policy("gelfusion", "small", [*TINY, "policy.gripper_symlog=0.0005"])
    with pytest.raises(ConfigError, match="gripper_symlog"):
        make_policy(
            "gelfusion", "small", [*TINY, *GRIPPERS["relative"], "policy.gripper_symlog=-1"]
        )


def test_normaliser_maps_fitted_range_to_unit_interval_and_survives_constant_dims():
    policy = make_policy("gelfusion", "small", TINY)
    batch = synthetic_batch(policy.config, 16)
    batch["action"][..., 9] = 0.05  # a gripper that never moves
    policy.fit_normalizer(
        {
            "obs": {
                k: batch["obs"][k]
                for k in ("robot0_eef_pos", "robot0_eef_rot_axis_angle", "robot0_gripper_width")
            },
            "action": batch["action"],
        }
    )
    _, reference = policy._poses(batch["obs"])
    normed = policy.normalizer.normalize(
        "action", policy._actions_to_model(batch["action"], reference)
    )
    assert torch.isfinite(normed).all()
    torch.testing.assert_close(normed[..., :3].amin((0, 1)), -torch.ones(3))
    torch.testing.assert_close(normed[..., :3].amax((0, 1)), torch.ones(3))
    assert torch.equal(normed[..., 9], torch.zeros_like(normed[..., 9]))


def test_parameter_groups_put_pretrained_vit_at_the_vision_lr():
    policy = make_policy(
        "gelfusion",
        "small",
        [*TINY, "policy.vision.pretrained=true", "policy.vision.weights=unused"],
    )
    groups = {g["name"]: g for g in policy.parameter_groups(3e-4, 3e-5, 1e-6)}
    assert groups["pretrained_encoders"]["lr"] == 3e-5 and groups["policy"]["lr"] == 3e-4
    n_vision = sum(p.numel() for p in policy.vision.parameters())
    assert sum(p.numel() for p in groups["pretrained_encoders"]["params"]) == n_vision
    assert sum(len(g["params"]) for g in groups.values()) == len(list(policy.parameters()))


def test_poses_and_dynamic_features_stay_fp32_under_bf16_autocast():
    policy = make_policy("gelfusion", "small", TINY)
    obs = synthetic_batch(policy.config, 2)["obs"]
    tail = policy.dynamic_dim + policy.proprio_dim
    expected, _, _ = policy.encode_observation(obs)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got, _, _ = policy.encode_observation(obs)
    assert torch.equal(got[:, -tail:], expected[:, -tail:])


def test_predict_action_accepts_numpy_observations():
    policy = make_policy("gelfusion", "small", TINY)
    obs = synthetic_batch(policy.config, 1)["obs"]
    as_numpy = {k: v.numpy() for k, v in obs.items()}
    assert torch.equal(
        policy.predict_action(obs, seed=0, num_inference_steps=1),
        policy.predict_action(as_numpy, seed=0, num_inference_steps=1),
    )


def test_constant_action_dimension_is_reproduced_whatever_the_network_outputs():
    """A gripper that never moves in the data must not come out metres off (clip keeps it)."""
    policy = make_policy("gelfusion", "small", TINY)
    batch = synthetic_batch(policy.config, 16)
    batch["action"][..., 9] = 0.018
    lowdim = ("robot0_eef_pos", "robot0_eef_rot_axis_angle", "robot0_gripper_width")
    policy.fit_normalizer({"obs": {k: batch["obs"][k] for k in lowdim}, "action": batch["action"]})
    with torch.no_grad():
        for p in policy.unet.parameters():  # an untrained, wildly wrong denoiser
            p.add_(torch.randn_like(p))
        actions = policy.predict_action(batch["obs"], seed=0)
    assert (actions[..., 9] - 0.018).abs().max() <= 1.0001e-4


def _clean_and_noisy(preset: str, over: list[str], noise: str, batch: int):
    """Two policies with the same weights, the second with a training-only `noise` setting; the
    observations, and the first's condition, which the second must reproduce outside training."""
    clean = make_policy(preset, "small", over)
    noisy = make_policy(preset, "small", [*over, noise])
    noisy.load_state_dict(clean.state_dict())
    obs = synthetic_batch(clean.config, batch)["obs"]
    with torch.no_grad():
        reference = clean.encode_observation(obs)
        torch.testing.assert_close(noisy.encode_observation(obs)[0], reference[0], rtol=0, atol=0)
    return clean, noisy.train(), obs, reference


def test_tactile_noise_perturbs_touch_in_training_only_by_its_share_of_the_spread():
    clean, noisy, obs, (reference, _, _) = _clean_and_noisy(
        "gelfusion", TINY, "policy.tactile_noise=0.5", 4
    )
    with torch.no_grad():
        first, second = noisy.encode_observation(obs)[0], noisy.encode_observation(obs)[0]
    proprio = clean.normalizer.normalize("proprio", clean._poses(obs)[0]).flatten(1).shape[1]
    threshold = clean.config.dynamic_threshold
    dynamic = 2 * dynamic_features(obs[GEL_LEFT].float(), threshold).flatten(1).shape[1]  # F_dyn
    fused = reference.shape[1] - proprio - dynamic
    assert not torch.allclose(first[:, :fused], reference[:, :fused])  # touch reaches the fusion
    assert not torch.allclose(first[:, :fused], second[:, :fused])  # a new draw every call
    torch.testing.assert_close(first[:, fused:], reference[:, fused:])  # F_dyn, proprio untouched
    features = torch.randn(256, 2, 16) * torch.linspace(0.1, 3.0, 16)
    share = (noisy._tactile_noise(features) - features).std(dim=(0, 1)) / features.std(dim=(0, 1))
    torch.testing.assert_close(share, torch.full((16,), 0.5), atol=0.06, rtol=0)


def test_negative_tactile_noise_is_refused():
    with pytest.raises(ConfigError, match="tactile_noise=-0.1 must be >= 0"):
        make_policy("gelfusion", "small", [*TINY, "policy.tactile_noise=-0.1"])


def test_proprio_noise_shifts_the_observed_tcp_xy_in_training_only_and_keeps_the_reference():
    """One horizontal shift per sample, the same in every observed frame (the motion between the
    frames survives), nothing else of the condition touched, and the pose the relative targets
    are measured from is the true one."""
    over = [*TINY, "policy.proprio_mode=absolute"]
    clean, noisy, obs, (reference, ref_pose, _) = _clean_and_noisy(
        "vision_only", over, "policy.proprio_noise=0.02", 64
    )
    with torch.no_grad():
        cond, pose, _ = noisy.encode_observation(obs)
    torch.testing.assert_close(pose.pose, ref_pose.pose, rtol=0, atol=0)
    t_o = clean.config.n_obs_steps
    diff = (cond - reference)[:, -t_o * 10 :].reshape(-1, t_o, 10)  # (B, T_o, 10) normalised
    assert diff[..., :2].abs().min() > 0  # x and y moved in every frame of every sample
    assert diff[..., 2:].abs().max() == 0  # the height, the rotation and the width did not
    torch.testing.assert_close(diff[:, 0, :2], diff[:, 1, :2])  # one draw per sample
    zeros = torch.zeros(4096, t_o, 10)
    shift = noisy._proprio_noise(zeros)[:, 0, :2]
    torch.testing.assert_close(shift.std(dim=0), torch.full((2,), 0.02), atol=0.001, rtol=0)


@pytest.mark.parametrize(
    "over, message",
    [
        (["policy.proprio_noise=-0.01"], "proprio_noise=-0.01 must be >= 0 metres"),
        (["policy.proprio_noise=0.02"], "needs use_proprio=true and absolute poses"),
        (
            [
                "policy.proprio_noise=0.02",
                "policy.action_mode=absolute",
                "policy.use_proprio=false",
            ],
            "needs use_proprio=true",
        ),
    ],
)
def test_proprio_noise_that_could_not_act_is_refused(over, message):
    with pytest.raises(ConfigError, match=message):
        make_policy("vision_only", "small", [*TINY, *over])


def test_without_proprioception_the_condition_ignores_the_pose_and_actions_still_follow_it():
    """use_proprio=false: neither the height nor the motion between the observed steps reaches
    the condition (they do with proprioception), and relative chunks still start from the live
    pose: the same chunk, 5 cm higher."""
    with_pose = make_policy("vision_only", "small", TINY)
    blind = make_policy("vision_only", "small", [*TINY, "policy.use_proprio=false"])
    assert with_pose.cond_dim - blind.cond_dim == with_pose.config.n_obs_steps * 10
    obs = synthetic_batch(blind.config, 2)["obs"]
    moved = {**obs, EEF_POS: obs[EEF_POS] + torch.tensor([0.0, 0.0, 0.05])}  # (B, T_o, 3)
    moved[EEF_POS][:, 0, 0] += 0.01  # and a 1 cm step between the two observed frames
    with torch.no_grad():
        cond = blind.encode_observation(obs)[0]
        torch.testing.assert_close(blind.encode_observation(moved)[0], cond, rtol=0, atol=0)
        seen = with_pose.encode_observation(obs)[0], with_pose.encode_observation(moved)[0]
        assert (seen[0] - seen[1]).abs().max() > 1e-3
        a = blind.predict_action(obs, seed=0)
        b = blind.predict_action(moved, seed=0)
    torch.testing.assert_close(b[..., :3], a[..., :3] + torch.tensor([0.0, 0.0, 0.05]))
