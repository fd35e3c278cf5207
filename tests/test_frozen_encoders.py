"""Pretrained encoder files and the frozen-encoder recipe: what loads where, what a mismatch says,
and that training on cached per-frame features computes exactly what training on images does."""

from __future__ import annotations

import copy

import pytest
import torch
from conftest import synthetic_batch
from test_train import TINY, make_store

from gelfusion.config import load_preset
from gelfusion.errors import CheckpointError, ConfigError
from gelfusion.models.encoder_file import read_encoders, save_encoders
from gelfusion.models.policy import CONTACT, DYNAMIC, FEATURES, GelFusionPolicy
from gelfusion.schema import CAMERA, GEL_LEFT, GEL_RIGHT


def tiny_config(preset: str = "gelfusion", extra=()):
    return load_preset(preset, "small", [*TINY, "policy.vision.pretrained=false", *extra])


def encoder_file(tmp_path, seed: int = 3):
    """An encoder file from a seeded random policy, and that policy (the weights to expect)."""
    torch.manual_seed(seed)
    source = GelFusionPolicy(tiny_config().policy)
    path = tmp_path / "encoders.safetensors"
    save_encoders(path, source.vision, source.tactile_left.frames, source.config, {"r2": 0.5})
    return path, source


def same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_file_loads_into_both_tactile_trunks_and_the_wrist(tmp_path):
    path, source = encoder_file(tmp_path)
    cfg = tiny_config(extra=[f"policy.encoders={path}"])
    policy = GelFusionPolicy(cfg.policy)
    assert same_weights(policy.vision, source.vision)
    assert same_weights(policy.tactile_left.frames, source.tactile_left.frames)
    assert same_weights(policy.tactile_right.frames, source.tactile_left.frames)
    assert policy.encoder_report == {"r2": 0.5}
    # the UNet is not in the file: it keeps its own initialisation
    assert not same_weights(policy.unet, source.unet)


def test_vision_only_takes_the_wrist_part(tmp_path):
    path, source = encoder_file(tmp_path)
    policy = GelFusionPolicy(tiny_config("vision_only", [f"policy.encoders={path}"]).policy)
    assert same_weights(policy.vision, source.vision)


def test_a_file_for_other_shapes_is_one_line(tmp_path):
    path, _ = encoder_file(tmp_path)
    cfg = tiny_config(extra=[f"policy.encoders={path}", "policy.vision.embed_dim=32"])
    with pytest.raises(
        CheckpointError, match=r"trained for vision.embed_dim=16, the policy has 32"
    ):
        GelFusionPolicy(cfg.policy)
    other = tiny_config(extra=[f"policy.encoders={path}", "policy.camera_shape=[48,48]"])
    with pytest.raises(CheckpointError, match=r"camera_shape"):
        GelFusionPolicy(other.policy)


def test_damaged_or_foreign_files_are_one_line(tmp_path):
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError, match="not a safetensors file"):
        read_encoders(junk)
    from safetensors.torch import save_file

    foreign = tmp_path / "foreign.safetensors"
    save_file({"w": torch.zeros(2)}, str(foreign))
    with pytest.raises(CheckpointError, match="gelfusion pretrain"):
        read_encoders(foreign)
    with pytest.raises(CheckpointError, match="not found"):
        read_encoders(tmp_path / "missing.safetensors")


def test_freezing_needs_a_file():
    with pytest.raises(ConfigError, match="freeze_encoders=true needs policy.encoders"):
        tiny_config(extra=["policy.freeze_encoders=true"])


def make_frozen_trainer(tmp_path, extra=(), preset: str = "gelfusion"):
    from gelfusion.train import Trainer

    path, _ = encoder_file(tmp_path)
    store = make_store(tmp_path / "store.zarr", n_episodes=4, length=12)
    cfg = tiny_config(
        preset,
        extra=[
            f"policy.encoders={path}",
            "policy.freeze_encoders=true",
            "train.batch_size=4",
            "train.max_steps=3",
            "data.augment=false",
            *extra,
        ],
    )
    return Trainer(cfg, store, tmp_path / "run", progress=False)


@pytest.fixture
def frozen_trainer(tmp_path):
    trainer = make_frozen_trainer(tmp_path)
    yield trainer
    trainer.close()


@pytest.fixture
def contact_trainer(tmp_path):
    trainer = make_frozen_trainer(tmp_path, ["policy.use_contact=true"])
    yield trainer
    trainer.close()


def test_cached_features_give_the_loss_of_the_images(frozen_trainer):
    """The same windows through the cache and through the encoders: the same condition and loss."""
    assert_cache_matches_images(frozen_trainer)
    # the window at an episode's first frame: both F_dyn pairs compare a frame with itself
    first = frozen_trainer.train_ds[0]["obs"]
    assert torch.count_nonzero(first[GEL_LEFT + DYNAMIC]) == 0


def test_cached_contact_channel_is_the_images_against_the_fitted_gel(contact_trainer):
    """F_con is cached like F_dyn, against the median of the training episodes' first frames."""
    policy, ds = contact_trainer.policy, contact_trainer.train_ds
    assert policy.cond_dim == GelFusionPolicy(tiny_config().policy).cond_dim + 2 * 3 * 2
    for i, key in enumerate((GEL_LEFT, GEL_RIGHT)):
        firsts = ds.first_frames(key)  # (n_episodes, 3, h, w)
        assert len(firsts) == len(ds.episodes)
        torch.testing.assert_close(policy.contact_background[i], firsts.median(0).values)
    assert_cache_matches_images(contact_trainer, {GEL_LEFT + CONTACT, GEL_RIGHT + CONTACT})
    exported = GelFusionPolicy.from_pretrained(contact_trainer.fit().policy_dir)
    torch.testing.assert_close(exported.contact_background, policy.contact_background)
    obs = synthetic_batch(exported.config, 2)["obs"]
    assert torch.isfinite(exported.predict_action(obs, seed=0)).all()
    with pytest.raises(ConfigError, match="background is not fitted"):
        GelFusionPolicy(tiny_config(extra=["policy.use_contact=true"]).policy).encode_observation(
            obs
        )


def test_standardised_contact_channel_reads_the_training_spread_at_unit_scale(tmp_path):
    """`contact_standardize`: F_con minus its training mean over its training spread, fitted on
    the split's frames, the same through the cache and the images, and saved with the policy."""
    from gelfusion.tactile import contact_geometry

    trainer = make_frozen_trainer(
        tmp_path, ["policy.use_contact=true", "policy.contact_standardize=true"]
    )
    try:
        policy, ds = trainer.policy, trainer.train_ds
        for i, key in enumerate((GEL_LEFT, GEL_RIGHT)):
            raw = contact_geometry(
                ds.spread_frames(key), policy.contact_background[i], policy.config.contact_threshold
            )  # (N, 3): every frame of the split (fewer than the cap)
            assert len(raw) == sum(ds.episode_ends[e] - ds.episode_starts[e] for e in ds.episodes)
            torch.testing.assert_close(policy.contact_mean[i], raw.mean(0))
            torch.testing.assert_close(policy.contact_std[i], raw.std(0).clamp_min(1e-3))
            # a pad reading the training mean is 0; one spread more along the pad is 1
            at_mean = {key + CONTACT: policy.contact_mean[i].expand(1, 2, 3).clone()}
            other = GEL_RIGHT if key == GEL_LEFT else GEL_LEFT
            at_mean[other + CONTACT] = torch.zeros(1, 2, 3)
            shifted = {k: v.clone() for k, v in at_mean.items()}
            shifted[key + CONTACT][..., 1] += policy.contact_std[i, 1]
            base, moved = policy.contact_features(at_mean)[i], policy.contact_features(shifted)[i]
            torch.testing.assert_close(base, torch.zeros(1, 6))
            torch.testing.assert_close(moved - base, torch.tensor([[0.0, 1, 0, 0, 1, 0]]))
        assert_cache_matches_images(trainer, {GEL_LEFT + CONTACT, GEL_RIGHT + CONTACT})
        exported = GelFusionPolicy.from_pretrained(trainer.fit().policy_dir)
        torch.testing.assert_close(exported.contact_std, policy.contact_std)
        torch.testing.assert_close(exported.contact_mean, policy.contact_mean)
    finally:
        trainer.close()
    with pytest.raises(ConfigError, match="contact_standardize=true .* needs use_contact=true"):
        tiny_config(extra=["policy.contact_standardize=true"])


def test_vision_only_reads_touch_through_the_contact_channel_alone(tmp_path):
    """No GelSight encoder, yet F_con of both pads is cached and in the condition."""
    trainer = make_frozen_trainer(tmp_path, ["policy.use_contact=true"], preset="vision_only")
    try:
        assert trainer.policy.fusion is None and trainer.policy.contact_dim == 2 * 3 * 2
        obs = trainer.train_ds[3]["obs"]
        assert {GEL_LEFT + CONTACT, GEL_RIGHT + CONTACT} <= set(obs)
        assert GEL_LEFT + FEATURES not in obs
        assert trainer.fit().policy_dir.exists()
    finally:
        trainer.close()


def assert_cache_matches_images(trainer, keys=frozenset()):
    ds = trainer.train_ds
    cached = torch.utils.data.default_collate([ds[i] for i in (0, 5, 9)])
    assert CAMERA not in cached["obs"] and GEL_LEFT not in cached["obs"]  # no images per sample
    assert {CAMERA + FEATURES, GEL_LEFT + DYNAMIC, GEL_RIGHT + FEATURES, *keys} <= set(
        cached["obs"]
    )
    ds.image_keys, features = list(ds.image_sizes), ds.features
    ds.features = {}
    images = torch.utils.data.default_collate([ds[i] for i in (0, 5, 9)])
    ds.features = features
    policy = trainer.policy.eval()
    cond_cached, _, _ = policy.encode_observation(cached["obs"])
    cond_images, _, _ = policy.encode_observation(images["obs"])
    torch.testing.assert_close(cond_cached, cond_images, rtol=1e-5, atol=1e-5)
    losses = []
    for batch in (cached, images):
        torch.manual_seed(0)
        losses.append(policy.compute_loss(batch)[0])
    torch.testing.assert_close(losses[0], losses[1], rtol=1e-5, atol=1e-6)


def test_frozen_encoders_stay_fixed_while_the_head_trains(frozen_trainer):
    policy = frozen_trainer.policy
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    frozen_trainer.fit()
    after = policy.state_dict()
    frozen = [
        n for n, _ in policy.named_parameters() if n.startswith(("vision.", "tactile_left.frames"))
    ]
    assert frozen and all(torch.equal(before[n], after[n]) for n in frozen)
    trained = [n for n, p in policy.named_parameters() if p.requires_grad]
    assert any(n.startswith("unet.") for n in trained)
    assert any(not torch.equal(before[n], after[n]) for n in trained)
    assert any(n.startswith("tactile_left.project") for n in trained)  # the projection learns
    # validation reports the open-loop error of the denoised chunks, in mm
    import json

    lines = (frozen_trainer.run_dir / "metrics.jsonl").read_text().splitlines()
    val = [json.loads(line) for line in lines if "val/action_mm" in line]
    assert val and all(0 < v["val/action_mm"] < 1e4 and v["val/gripper_mm"] >= 0 for v in val)


def test_exported_policy_acts_from_images(frozen_trainer):
    """The exported policy holds the frozen encoders: it runs on raw observations, no file needed."""
    result = frozen_trainer.fit()
    exported = GelFusionPolicy.from_pretrained(result.policy_dir)
    assert same_weights(exported.vision, frozen_trainer.policy.vision)
    obs = synthetic_batch(exported.config, 2)["obs"]
    action = exported.predict_action(obs, seed=0)
    assert action.shape == (2, exported.config.action_horizon, 10)
    assert torch.isfinite(action).all()
    torch.testing.assert_close(action, exported.predict_action(obs, seed=0))


def test_feature_views_bring_the_augmentation_back_to_the_cache(tmp_path):
    """data.feature_views: view 0 is the unaugmented cache, the others differ from it and from
    each other, a view's F_dyn pairs share one draw (a frame against itself stays 0), training
    windows draw views reproducibly from their seed, validation windows take view 0."""
    from gelfusion.training.features import frame_feature_tables
    from gelfusion.training.order import SeededSamples

    views = ["data.augment=true", "data.feature_views=3", "policy.use_contact=true"]
    trainer = make_frozen_trainer(tmp_path, views)
    try:
        ds, policy = trainer.train_ds, trainer.policy
        single = frame_feature_tables(policy, ds, torch.device("cpu"))
        for name, table in ds.features.items():
            assert table.shape == (3, *single[name].shape)
            torch.testing.assert_close(table[0], single[name])
        camera = ds.features[CAMERA + FEATURES]  # (3, N, d)
        assert not torch.allclose(camera[1], camera[0])
        assert not torch.allclose(camera[2], camera[1])
        assert not torch.allclose(ds.features[GEL_LEFT + CONTACT][1], single[GEL_LEFT + CONTACT])
        starts = ds.episode_starts  # each episode's first frame is compared with itself
        assert torch.count_nonzero(ds.features[GEL_LEFT + DYNAMIC][:, starts]) == 0

        def view_of(obs) -> int:
            frame = int(ds.current[5])  # the window's last camera frame
            rows = camera[:, frame]  # (3, d)
            return int((rows - obs[CAMERA + FEATURES][-1]).abs().sum(-1).argmin())

        seeded = SeededSamples(ds)
        drawn = {view_of(seeded[(5, seed)]["obs"]) for seed in range(24)}
        assert drawn == {0, 1, 2}
        again = seeded[(5, 7)]["obs"]
        torch.testing.assert_close(again, seeded[(5, 7)]["obs"])
        plain = copy.copy(ds)
        plain.augment = False  # a validation window
        assert {view_of(SeededSamples(plain)[(5, seed)]["obs"]) for seed in range(8)} == {0}
        assert trainer.fit().policy_dir.exists()
    finally:
        trainer.close()


def test_feature_views_refuse_what_they_cannot_view(tmp_path):
    from gelfusion.train import Trainer

    with pytest.raises(ConfigError, match="feature_views=0 must be >= 1"):
        tiny_config(extra=["data.feature_views=0"])
    with pytest.raises(ConfigError, match="needs augment=true"):
        tiny_config(extra=["data.feature_views=2", "data.augment=false"])
    store = make_store(tmp_path / "store.zarr", n_episodes=2, length=6)
    with pytest.raises(ConfigError, match="needs policy.freeze_encoders=true"):
        Trainer(tiny_config(extra=["data.feature_views=2"]), store, tmp_path / "run")
