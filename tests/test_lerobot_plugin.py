"""GelFusion inside LeRobot: `lerobot-train --policy.type=gelfusion` on an exported store trains
the small preset for a few CPU steps, and its checkpoint loads back as a gelfusion policy."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot_support import make_store, require

require("lerobot")
plugin = require("lerobot_policy_gelfusion")

from gelfusion.data import lerobot as bridge  # noqa: E402
from gelfusion.models.policy import GelFusionPolicy as GelFusionModel  # noqa: E402


def test_lerobot_discovers_the_plugin():
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()  # what lerobot-train does first
    assert "gelfusion" in PreTrainedConfig.get_known_choices()
    assert get_policy_class("gelfusion") is plugin.GelFusionPolicy


def test_lerobot_train_runs_and_the_checkpoint_loads_back(tmp_path):
    store = make_store(tmp_path / "s.zarr", lengths=(12, 10), camera=(96, 96), tactile=(64, 64))
    data = tmp_path / "ds"
    bridge.export_store(store, data, repo_id="test/wipe")
    out = tmp_path / "run"
    cmd = [
        str(Path(sys.executable).with_name("lerobot-train")),
        "--policy.type=gelfusion",
        "--policy.push_to_hub=false",
        "--policy.device=cpu",
        "--dataset.repo_id=test/wipe",
        f"--dataset.root={data}",
        f"--output_dir={out}",
        "--steps=3",
        "--batch_size=2",
        "--num_workers=0",
        "--save_freq=3",
        "--log_freq=1",
        "--trackio.enable=false",
        "--seed=0",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    run = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    pretrained = out / "checkpoints" / "last" / "pretrained_model"
    assert (pretrained / "model.safetensors").is_file()

    lerobot_policy = plugin.GelFusionPolicy.from_pretrained(pretrained)
    model = plugin.load_gelfusion_policy(pretrained)
    assert isinstance(model, GelFusionModel) and bool(model.normalizer.fitted)
    for (name, a), (_, b) in zip(
        lerobot_policy.model.state_dict().items(), model.state_dict().items(), strict=True
    ):
        assert torch.equal(a, b), name
    # The normaliser was fitted on the dataset, not left at identity.
    assert not torch.all(model.normalizer.state_dict()["action__scale"] == 1)
    assert "loss" in run.stdout + run.stderr

    # The same observation gives the same actions through LeRobot's API and gelfusion's.
    g = torch.Generator().manual_seed(1)
    batch = {
        "observation.images.wrist": torch.rand(1, 2, 3, 96, 96, generator=g),
        "observation.images.gel_left": torch.rand(1, 2, 3, 64, 64, generator=g),
        "observation.images.gel_right": torch.rand(1, 2, 3, 64, 64, generator=g),
        "observation.state": torch.tensor([[[0.1, 0.0, 0.2, 0.0, 0.1, 0.0, 0.04]] * 2]),
    }
    torch.manual_seed(5)
    via_lerobot = lerobot_policy.predict_action_chunk(batch)
    torch.manual_seed(5)
    via_gelfusion = model.predict_action(lerobot_policy.gelfusion_obs(batch))
    assert via_lerobot.shape == (1, 16, 10)
    torch.testing.assert_close(via_lerobot, via_gelfusion)

    # LeRobot's control loop: one frame in, one action out, a new chunk every n_action_steps.
    lerobot_policy.reset()
    frame = {k: v[:, -1] for k, v in batch.items()}
    actions = [lerobot_policy.select_action(frame) for _ in range(9)]
    assert all(a.shape == (1, 10) for a in actions)
    assert len(lerobot_policy._action_queue) == 8 - 1  # the 9th action opened a second chunk

    # And the gelfusion-format copy is what `gelfusion eval --policy` opens.
    saved = plugin.save_as_gelfusion(pretrained, tmp_path / "gelfusion_policy")
    again = GelFusionModel.from_pretrained(saved)
    for a, b in zip(again.state_dict().values(), model.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert np.isfinite(via_lerobot.numpy()).all()


def test_the_contact_channel_is_refused_in_one_line():
    """Its no-contact gel is fitted by `gelfusion train`; LeRobot's stats cannot fit it."""
    with pytest.raises(ValueError, match="policy.use_contact is not trained through LeRobot"):
        plugin.GelFusionConfig(overrides=["policy.use_contact=true"])
