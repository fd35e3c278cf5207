"""`gelfusion pretrain`: privileged labels, noisy expert data, encoder training and its file.

The labels must follow the scene (the peg's label moves with the peg, a pad's force label is 0
in the air and > 0 in a grasp); a tiny run must write a file every policy of its encoders loads
with exactly the trained weights, learn a real signal (beat the labels-mean baseline), be
deterministic under a seed; the CLI refuses bad input in one line before any simulation.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import TINY

from gelfusion import schema
from gelfusion.cli import main
from gelfusion.config import load_preset
from gelfusion.data.transforms import ImageTransform
from gelfusion.errors import CheckpointError, ConfigError
from gelfusion.models.encoder_file import (
    load_encoders,
    read_encoders,
    read_label_head,
    save_encoders,
)
from gelfusion.models.policy import GelFusionPolicy
from gelfusion.pretrain import (
    PRETRAIN_SEED,
    Frames,
    LabelCompander,
    PretrainConfig,
    _episode,
    collect_frames,
    format_report,
    metrics_by_phase,
    phase_weights,
    pretrain,
    record_episode,
    regression_metrics,
    split_episodes,
    train_encoders,
    training_augmentation,
    transformed_images,
)
from gelfusion.sim import get_task, make_env
from gelfusion.sim.labels import SIDES
from gelfusion.sim.perturbation import Perturbation


def _labels(task: str):
    fn, spec = get_task(task).labels()
    return fn, spec


def _reset(env, sc):
    return env.reset(seed=sc.seed, options={"scenario": sc})


def test_insertion_labels_follow_the_peg_and_the_grasp():
    fn, spec = _labels("insertion")
    env = make_env("insertion", size="small")
    try:
        a, b = get_task("insertion").train_scenarios(2, seed=PRETRAIN_SEED)
        _, info_a = _reset(env, a)
        la = fn(env.unwrapped, info_a)
        _, info_b = _reset(env, b)
        lb = fn(env.unwrapped, info_b)
        V, T = spec.vision_names, spec.tactile_names
        peg = [V.index(f"peg_tip_{c}") for c in "xy"]
        # same start pose, other scenario: the peg's label moves by the peg's displacement
        moved = np.linalg.norm(np.subtract(a.peg_xy, b.peg_xy))
        assert np.linalg.norm(la.vision[peg] - lb.vision[peg]) == pytest.approx(moved, abs=2e-3)
        for lab in (la, lb):
            assert lab.vision.dtype == np.float32 and np.all(np.isfinite(lab.vision))
            assert lab.vision[V.index("held")] == 0.0
            for s in SIDES:
                assert lab.tactile[s][T.index("pad_force")] == 0.0  # in the air
                assert lab.tactile[s][T.index("max_depth")] == 0.0
        # the expert grasps the peg: force, depth and contact appear on both pads
        expert = get_task("insertion").expert_factory()(privileged_contact=True, seed=0)
        obs, info = _reset(env, b)
        expert.reset(env.unwrapped)
        for _ in range(60):
            obs, _, _, _, info = env.step(expert.act(obs, info))
            if info["held"]:
                break
        held = fn(env.unwrapped, info)
        assert held.vision[V.index("held")] == 1.0
        # the peg's tip hangs below the TCP (+z of the TCP frame points to the fingertips)
        assert held.vision[V.index("peg_tip_z")] > 0.03
        for s in SIDES:
            assert held.tactile[s][T.index("pad_force")] > np.log1p(0.2)
            assert held.tactile[s][T.index("peg_force")] > 0
            assert held.tactile[s][T.index("max_depth")] > 0.1  # mm
            assert held.tactile[s][T.index("contact_area")] > 0
    finally:
        env.close()


@pytest.mark.parametrize("task", ["wipe", "chip_pick"])
def test_wipe_and_chip_labels_are_finite_and_read_the_scene(task):
    fn, spec = _labels(task)
    env = make_env(task, size="small")
    try:
        sc = get_task(task).train_scenarios(1, seed=PRETRAIN_SEED)[0]
        _, info = _reset(env, sc)
        lab = fn(env.unwrapped, info)
        assert lab.vision.shape == (len(spec.vision),)
        assert all(lab.tactile[s].shape == (len(spec.tactile),) for s in SIDES)
        V, T = spec.vision_names, spec.tactile_names
        if task == "wipe":  # the eraser is held at reset, above the board
            assert lab.vision[V.index("board_clearance")] > 0.005
            assert lab.vision[V.index("board_normal_z")] < -0.99  # the board faces the TCP
            assert lab.vision[V.index("erased")] == 0.0
            for s in SIDES:
                assert lab.tactile[s][T.index("pad_force")] > 0
                assert lab.tactile[s][T.index("board_force")] == 0.0
        else:  # the chip waits below the open gripper
            assert lab.vision[V.index("chip_length")] == pytest.approx(sc.length)
            assert lab.vision[V.index("chip_z")] > 0.05  # below the TCP
            for s in SIDES:
                assert lab.tactile[s][T.index("chip_force")] == 0.0
                assert lab.tactile[s][T.index("pad_force")] == 0.0
    finally:
        env.close()


def test_wipe_wrist_labels_carry_no_contact_state():
    """Pressed into the board, the wrist's clearance label is 0 whatever the force: how hard the
    felt presses is in the tactile labels only, so a vision-only head cannot learn it from them."""
    fn, spec = _labels("wipe")
    env = make_env("wipe", size="small")
    try:
        sc = get_task("wipe").train_scenarios(1, seed=PRETRAIN_SEED)[0]
        obs, info = _reset(env, sc)
        expert = get_task("wipe").expert_factory()(privileged_contact=True, seed=0)
        expert.reset(env.unwrapped)
        pressed = []
        for _ in range(400):
            obs, _, done, _, info = env.step(expert.act(obs, info))
            if info["board_force"] > 2.0:
                pressed.append(fn(env.unwrapped, info))
            if done or len(pressed) >= 5:
                break
        assert len(pressed) >= 5, "the expert never pressed the board"
        V, T = spec.vision_names, spec.tactile_names
        for lab in pressed:
            assert lab.vision[V.index("board_clearance")] == 0.0
            assert all(lab.tactile[s][T.index("board_force")] > np.log1p(2.0) for s in SIDES)
    finally:
        env.close()


def test_pretraining_scenarios_are_neither_the_test_set_nor_the_demonstrations():
    for name in ("wipe", "insertion", "chip_pick"):
        spec = get_task(name)
        cfg = PretrainConfig(task=name)
        ours = {s.seed for s in spec.train_scenarios(cfg.episodes, seed=cfg.scenario_seed)}
        assert not ours & {s.seed for s in spec.test_scenarios()}
        assert not ours & {s.seed for s in spec.train_scenarios(cfg.episodes, seed=0)}


def test_perturbation_moves_position_and_width_in_bursts():
    action = np.array([0.1, 0.2, 0.3, 1, 0, 0, 0, 1, 0, 0.001], np.float32)
    clean = Perturbation(np.random.default_rng(0), 0.0, 0.0, 1.0)
    assert np.array_equal(clean(action), action)
    noisy = Perturbation(np.random.default_rng(0), 0.003, 0.003, 0.2)
    out = np.stack([noisy(action) for _ in range(400)])
    shifted = np.any(out[:, :3] != action[:3], axis=1)
    assert 0.2 < shifted.mean() < 0.9  # bursts, with clean steps between them
    assert np.all(out[:, 3:9] == action[3:9])  # the rotation is the expert's
    assert np.all(out[:, 9] >= 0)
    assert 0.001 < np.std(out[shifted, 0]) < 0.006


class _Gate:
    """A stand-in `Perturbation` that records, per step, the expert's phase and the gate."""

    def __init__(self, expert):
        self.expert, self.calls = expert, []

    def __call__(self, action, active=True):
        self.calls.append((self.expert.phase, active))
        return action


@pytest.mark.parametrize("free_space_only", [False, True])
def test_free_space_noise_leaves_the_experts_fine_phases_clean(free_space_only):
    """`noise_phases="free_space"`: the bursts' gate is open exactly in the expert's
    FREE_SPACE_PHASES (approach, descent, carry), closed while it settles, closes and inserts;
    "all" keeps it open. Each frame carries the phase the expert was in when it was seen."""
    env = make_env("insertion", size="small", max_episode_steps=80)
    try:
        expert = get_task("insertion").expert_factory()(privileged_contact=True, seed=0)
        gate = _Gate(expert)
        sc = get_task("insertion").train_scenarios(1, seed=PRETRAIN_SEED)[0]
        ep = record_episode(env, expert, sc, _labels("insertion")[0], gate, free_space_only)
    finally:
        env.close()
    phases = [ph for ph, _ in gate.calls]
    assert {"approach", "settle", "close", "lift"} <= set(phases)  # 80 steps reach the lift
    for ph, active in gate.calls:
        assert active == (not free_space_only or ph in expert.FREE_SPACE_PHASES), ph
    # frame 0 is the reset (approach); frame t + 1 is seen after the expert's t-th action
    assert list(ep["expert_phase"]) == ["approach", *phases]
    assert len(ep["expert_phase"]) == len(ep["vision"])


def test_offset_grasps_put_the_carried_peg_off_the_tcp_in_the_labels():
    """`grasp_offset`: the pretraining expert closes beside the peg's centre, so in the frames
    where it carries the peg the wrist label of the tip (in the TCP frame) sits off the TCP along
    the pads, by the close's offset; the clean expert's stays within 1.2 mm of it."""
    x = get_task("insertion").labels()[1].vision_names.index("peg_tip_x")

    def carried_x(**options):
        cfg = PretrainConfig(task="insertion", episodes=3, noise=0.0, width_noise=0.0, **options)
        env = make_env("insertion", size="small")
        try:
            planned = get_task("insertion").train_scenarios(3, seed=cfg.scenario_seed)
            eps = [_episode(env, cfg, planned, i) for i in range(3)]
        finally:
            env.close()
        assert all(ep["success"] for ep in eps)
        return [
            np.median(ep["vision"][np.isin(ep["expert_phase"], ["transport", "lower"]), x])
            for ep in eps
        ]

    clean, offset = carried_x(), carried_x(grasp_offset=0.006)
    assert np.abs(clean).max() < 0.0012
    assert 0.002 < np.abs(offset).max() < 0.006 + 0.0012
    with pytest.raises(ConfigError, match="has no peg"):
        PretrainConfig(task="wipe", grasp_miss=0.004)


def test_a_missed_carry_puts_frames_of_the_peg_beside_the_hole_in_the_labels():
    """`hole_miss`: the pretraining expert lowers the peg beside the hole and slides it over, so
    the wrist's hole label (in the TCP frame) runs from the miss to the hole across the "shift"
    frames; the clean expert has no such frame and its lowered peg sits over the hole."""
    names = get_task("insertion").labels()[1].vision_names
    xy = [names.index("hole_x"), names.index("hole_y")]

    def hole_xy(**options):
        cfg = PretrainConfig(task="insertion", episodes=2, noise=0.0, width_noise=0.0, **options)
        env = make_env("insertion", size="small")
        try:
            planned = get_task("insertion").train_scenarios(2, seed=cfg.scenario_seed)
            ep = _episode(env, cfg, planned, 1)
        finally:
            env.close()
        assert ep["success"]
        phase = ep["expert_phase"]
        return {p: np.linalg.norm(ep["vision"][phase == p][:, xy], axis=1) for p in set(phase)}

    clean, missed = hole_xy(), hole_xy(hole_miss=0.03)
    assert "shift" not in clean
    shift = missed["shift"]  # frames of the peg lowered beside the hole, 1-3 cm from it
    assert len(shift) >= 5 and 0.01 < shift.max() < 0.03 + 0.008
    assert shift[-1] < shift.max() - 0.005  # brought toward it
    assert missed["align"][-1] < 0.004 and clean["align"][-1] < 0.004  # and over it
    with pytest.raises(ConfigError, match="--hole-miss"):
        PretrainConfig(task="insertion", hole_miss=0.04)


def test_balanced_phases_give_each_phase_an_equal_share():
    phase = np.array(["approach"] * 90 + ["settle"] * 6 + ["close"] * 4)
    w = phase_weights(phase)
    assert w.sum() == pytest.approx(1.0)
    for ph in ("approach", "settle", "close"):
        assert w[phase == ph].sum() == pytest.approx(1 / 3)
    draws = np.random.default_rng(0).choice(len(phase), size=30_000, p=w)
    assert np.mean(phase[draws] == "close") == pytest.approx(1 / 3, abs=0.02)


def test_per_phase_rows_score_against_the_phases_own_spread():
    """A prediction that knows only each phase's mean has R^2 0 within the phase and the phase's
    std as RMSE; a phase with fewer than 20 validation frames gets no row."""
    rng = np.random.default_rng(0)
    phase = np.array(["far"] * 50 + ["near"] * 40 + ["close"] * 5)
    y = np.concatenate([rng.normal(0.1, 0.05, 50), rng.normal(0.0, 0.005, 40), np.zeros(5)])[
        :, None
    ]
    pred = np.where(phase == "far", y[:, 0][phase == "far"].mean(), 0.0)
    pred = np.where(phase == "near", y[:, 0][phase == "near"].mean(), pred)[:, None]
    rows = metrics_by_phase(phase, y, pred, np.array([0.05]), (("tip_x", "m"),))
    assert list(rows) == ["far", "near"]
    near = rows["near"]["tip_x"]
    assert rows["near"]["frames"] == 40 and near["r2"] == pytest.approx(0.0, abs=1e-9)
    assert near["rmse"] == pytest.approx(near["std"]) and near["std"] < 0.01
    report = {"vision": {"tip_x": near}, "tactile": {}, "vision_by_phase": rows}
    table = format_report(report).splitlines()
    assert table[-1].split()[:2] == ["near", "40"]
    assert table[-1].split()[2] == f"{near['rmse'] * 1000:.3g}/{near['std'] * 1000:.3g}"


def test_regression_metrics_against_the_mean():
    y = np.array([[0.0, 1.0], [1.0, 1.0], [2.0, 1.0]])
    m = regression_metrics(y, y.copy(), baseline=np.array([1.0, 1.0]))
    assert m[0]["r2"] == pytest.approx(1.0) and m[0]["rmse"] == 0.0
    assert m[0]["baseline_r2"] == pytest.approx(0.0)
    assert m[0]["baseline_rmse"] == pytest.approx(np.sqrt(2 / 3))
    assert m[1]["r2"] is None  # a constant label has no R^2


def test_episode_split_is_seeded_and_disjoint():
    train, val = split_episodes(10, 0.2, seed=3)
    assert len(val) == 2 and not set(train) & set(val) and len(train) + len(val) == 10
    assert split_episodes(10, 0.2, seed=3) == (train, val)
    assert split_episodes(2, 0.01, seed=0)[1]  # at least one validation episode


# A few short noisy episodes: the file's mechanics (seconds). LEARN: enough to learn (a minute).
TINY_CFG = dict(task="insertion", overrides=TINY, episodes=2, max_steps=12, epochs=1, batch_size=8)
LEARN_CFG = dict(
    task="insertion",
    overrides=[*TINY, "policy.vision.patch_size=8"],
    episodes=4,
    max_steps=50,
    epochs=12,
    batch_size=16,
    lr=2e-3,
)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("pretrain") / "enc.safetensors"
    cfg = PretrainConfig(**TINY_CFG)
    return cfg, out, pretrain(cfg, out, progress=False)


def _policy(preset: str, overrides=()):
    return GelFusionPolicy(load_preset(preset, "small", [*TINY, *overrides]).policy, False)


def _same(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_the_file_loads_into_every_policy_with_the_trained_weights(tiny_run):
    cfg, out, result = tiny_run
    for preset in ("gelfusion", "concat_fusion", "long_horizon_3", "vision_only"):
        policy = _policy(preset)
        assert not _same(policy.vision, result.vision)  # random init before loading
        report = load_encoders(policy, out)
        assert report["task"] == "insertion" and report["frames"]["train"] > 0
        assert _same(policy.vision, result.vision)
        if preset != "vision_only":
            assert _same(policy.tactile_left.frames, result.tactile)
            assert _same(policy.tactile_right.frames, result.tactile)
    _, _, report = read_encoders(out)
    assert set(report["vision"]) == set(get_task("insertion").labels()[1].vision_names)


@pytest.mark.slow
def test_the_trained_encoders_learn_a_real_signal():
    """Four 5-second episodes, 108 steps: validation (another scenario) beats the labels' mean."""
    r = train_encoders(
        PretrainConfig(**LEARN_CFG), collect_frames(PretrainConfig(**LEARN_CFG), False), False
    ).report
    assert r["loss"]["tactile_last"] < 0.2 * r["loss"]["tactile_first"]
    assert r["loss"]["vision_last"] < r["loss"]["vision_first"]
    for part, name, r2 in (
        ("tactile", "pad_force", 0.5),
        ("tactile", "max_depth", 0.5),
        ("vision", "held", 0.2),  # the peg between the fingers, seen by the wrist camera
        ("vision", "peg_tip_z", 0.05),  # the descent towards the peg
    ):
        m = r[part][name]
        assert m["r2"] > r2 and m["rmse"] < m["baseline_rmse"], (name, m)
    table = format_report(r)
    assert "peg_tip_z" in table and "peg_box_force" in table


def test_a_file_for_other_shapes_is_refused_in_one_line(tiny_run):
    _, out, _ = tiny_run
    for overrides, name in (
        (["policy.camera_shape=[48,48]"], "camera_shape"),
        (["policy.vision.depth=2"], "vision.depth"),
        (["policy.tactile.resnet_width=16", "policy.tactile.pool_head_dim=16"], "tactile"),
    ):
        with pytest.raises(CheckpointError, match=name) as err:
            load_encoders(_policy("gelfusion", overrides), out)
        assert "\n" not in str(err.value)


def test_the_file_keeps_the_label_head_that_reads_the_wrist_features_in_metres(tmp_path):
    """The encoder file's label head on its own encoder's features gives, on the validation
    frames, the per-label RMSE the report holds (companded labels: the inverse is applied)."""
    cfg = PretrainConfig(**{**TINY_CFG, "label_symlog": 0.01})
    episodes = collect_frames(cfg, progress=False)
    out = tmp_path / "enc.safetensors"
    result = train_encoders(cfg, episodes, False)
    save_encoders(
        out, result.vision, result.tactile, result.config.policy, result.report, result.label_head
    )
    head = read_label_head(out)
    assert head.names == get_task("insertion").labels()[1].vision_names and not head.training
    policy = _policy("vision_only")
    load_encoders(policy, out)
    _, val_ids = split_episodes(len(episodes), cfg.val_ratio, cfg.seed)
    val = Frames.of([episodes[i] for i in val_ids], result.config.policy)
    cam_tf = ImageTransform(schema.CAMERA, training_augmentation(result.config))
    frames = transformed_images(
        cam_tf, val.camera, train=False
    )  # (N, 3, H, W): as the report's predictions
    with torch.no_grad():
        pred = head(policy.vision.encode_frames(frames)).numpy()
    for name in ("peg_tip_x", "hole_y", "held"):
        i, m = head.index(name), result.report["vision"][name]
        rmse = float(np.sqrt(np.mean((pred[:, i] - val.vision[:, i]) ** 2)))
        assert rmse == pytest.approx(m["rmse"], rel=1e-3, abs=1e-6), name
    with pytest.raises(ValueError, match="'nope' not in the head's labels"):
        head.index("nope")
    bare = tmp_path / "bare.safetensors"  # a file written without it
    save_encoders(bare, result.vision, result.tactile, result.config.policy, result.report)
    with pytest.raises(CheckpointError, match="no vision label head") as err:
        read_label_head(bare)
    assert str(bare) in str(err.value) and "\n" not in str(err.value)


def test_training_is_deterministic_under_a_seed():
    cfg = PretrainConfig(**TINY_CFG)
    episodes = collect_frames(cfg, progress=False)
    a, b = train_encoders(cfg, episodes, False), train_encoders(cfg, episodes, False)
    assert _same(a.vision, b.vision) and _same(a.tactile, b.tactile)
    assert a.report["vision"] == b.report["vision"]
    c = train_encoders(PretrainConfig(**{**TINY_CFG, "seed": 1}), episodes, False)
    assert not _same(a.vision, c.vision)


def test_label_phases_ask_the_hole_only_of_frames_that_can_show_it():
    """With `label_phases`, a hole label in a phase before the carry (the wrist and palm hide the
    hole there) gives no gradient: shuffling those labels among themselves leaves the trained
    weights bit for bit; without it they move."""
    spec = get_task("insertion").labels()[1]
    asked = spec.asked(np.array(["approach", "lift", "transport", "align"]))
    hole = [spec.vision_names.index(f"hole_{a}") for a in "xyz"]
    assert asked[:, hole].tolist() == [[False] * 3, [False] * 3, [True] * 3, [True] * 3]
    assert asked[:, [spec.vision_names.index("peg_tip_x")]].all()

    cfg = PretrainConfig(**TINY_CFG)
    episodes = collect_frames(cfg, progress=False)
    for e in episodes:  # the second half of each episode stands for the carry
        e["expert_phase"] = e["expert_phase"].copy()
        e["expert_phase"][len(e["expert_phase"]) // 2 :] = "transport"
    shuffled = [dict(e) for e in episodes]
    rng = np.random.default_rng(0)
    for e in shuffled:
        early = np.flatnonzero(e["expert_phase"] != "transport")
        v = e["vision"].copy()
        v[np.ix_(early, hole)] = v[np.ix_(rng.permutation(early), hole)]
        e["vision"] = v
    assert any(not np.array_equal(a["vision"], b["vision"]) for a, b in zip(episodes, shuffled))
    masked = PretrainConfig(**{**TINY_CFG, "label_phases": True})
    a, b = train_encoders(masked, episodes, False), train_encoders(masked, shuffled, False)
    assert _same(a.vision, b.vision) and _same(a.tactile, b.tactile)
    c, d = train_encoders(cfg, episodes, False), train_encoders(cfg, shuffled, False)
    assert not _same(c.vision, d.vision)


def test_the_near_hole_labels_are_asked_and_scaled_only_over_the_hole():
    """`hole_near_*` is the hole's xy in the TCP frame, asked only while the peg is over or beside
    the hole, with or without `label_phases`: shuffling it among the other frames leaves the
    trained weights bit for bit, shuffling it over the hole does not; its standardisation is over
    the frames that ask it, and the report scores it there only."""
    spec = get_task("insertion").labels()[1]
    names = spec.vision_names
    near = [names.index("hole_near_x"), names.index("hole_near_y")]
    hole = [names.index("hole_x"), names.index("hole_y")]
    asked = spec.asked(np.array(["approach", "transport", "shift", "align"]), every=False)
    assert asked[:, near].tolist() == [[False] * 2, [False] * 2, [True] * 2, [True] * 2]
    assert np.delete(asked, near, axis=1).all()  # the others are asked everywhere

    cfg = PretrainConfig(**TINY_CFG)
    episodes = collect_frames(cfg, progress=False)
    for e in episodes:  # the second half of each episode stands for the frames over the hole
        np.testing.assert_array_equal(e["vision"][:, near], e["vision"][:, hole])
        e["expert_phase"] = e["expert_phase"].copy()
        e["expert_phase"][len(e["expert_phase"]) // 2 :] = "align"
        e["vision"] = e["vision"].copy()
        e["vision"][:, near] += np.linspace(0, 0.02, len(e["vision"]))[:, None]  # distinct rows

    def shuffled(where):
        rng, out = np.random.default_rng(0), []
        for e in episodes:
            rows = np.flatnonzero(where(e["expert_phase"]))
            v = e["vision"].copy()
            v[np.ix_(rows, near)] = v[np.ix_(rng.permutation(rows), near)]
            out.append({**e, "vision": v})
        return out

    base = train_encoders(cfg, episodes, False)
    away = train_encoders(cfg, shuffled(lambda ph: ph != "align"), False)
    over = train_encoders(cfg, shuffled(lambda ph: ph == "align"), False)
    assert _same(base.vision, away.vision) and not _same(base.vision, over.vision)
    _, val_ids = split_episodes(len(episodes), cfg.val_ratio, cfg.seed)
    train = np.concatenate(
        [
            e["vision"][e["expert_phase"] == "align"]
            for i, e in enumerate(episodes)
            if i not in val_ids
        ]
    )
    companded = LabelCompander([u for _, u in spec.vision], cfg.label_symlog)(train)
    mean = base.label_head.mean.numpy()
    np.testing.assert_allclose(mean[near], companded[:, near].mean(axis=0), rtol=1e-5)
    val = episodes[val_ids[0]]
    over_val = val["expert_phase"] == "align"
    rmse = base.report["vision"]["hole_near_x"]["baseline_rmse"]
    want = np.sqrt(((val["vision"][over_val, near[0]] - mean[near[0]]) ** 2).mean())
    assert rmse == pytest.approx(want, rel=1e-4)
    # by phase: scored where asked, a "-" in the table elsewhere
    phase = np.array(["transport"] * 20 + ["align"] * 20)
    y = np.random.default_rng(0).normal(size=(40, 2))
    labels = (("hole_x", "m"), ("hole_near_x", "m"))
    ask = np.stack([np.ones(40, bool), phase == "align"], axis=1)
    rows = metrics_by_phase(phase, y, y * 0, np.zeros(2), labels, ask)
    assert "hole_near_x" not in rows["transport"] and "hole_near_x" in rows["align"]
    report = {
        "vision": {
            n: {"unit": u, **m} for (n, u), m in zip(labels, regression_metrics(y, y, y[0]))
        },
        "tactile": {},
        "vision_by_phase": rows,
    }
    transport = next(r for r in format_report(report).splitlines() if r.startswith("transport"))
    assert transport.split()[-1] == "-"


def test_an_encoder_larger_than_the_size_is_pretrained_on_frames_rendered_at_its_input():
    """A policy.camera_shape above the size's 96 px renders the wrist at that shape (the frames
    an evaluation at that shape sees), not 96 px frames upsampled; smaller shapes are resized."""
    short = {**TINY_CFG, "max_steps": 3}
    wide = PretrainConfig(**{**short, "overrides": [*TINY, "policy.camera_shape=[112,112]"]})
    assert collect_frames(wide, progress=False)[0][schema.CAMERA].shape[1:3] == (112, 112)
    base = collect_frames(PretrainConfig(**short), progress=False)
    assert base[0][schema.CAMERA].shape[1:3] == (96, 96)  # TINY's 32 px: the size's frames


def test_companded_labels_weigh_the_last_centimetres_and_invert_exactly():
    compand = LabelCompander(["m", "m", "flag"], 0.01)
    y = np.array([[0.0, 0.3, 1.0], [0.005, 0.305, 0.0], [-0.2, -0.001, 1.0]], np.float32)
    z = compand(y)
    assert np.array_equal(z[:, 2], y[:, 2])  # a flag is not a position
    near, far = z[1, 0] - z[0, 0], z[1, 1] - z[0, 1]  # the same 5 mm, at 0 and at 30 cm
    assert far < 0.1 * near and abs(z[2, 1] - y[2, 1]) < 1e-4  # ~linear within S of the target
    assert np.allclose(compand.inverse(z), y, atol=1e-6)
    assert compand.inverse(compand(y)).dtype == np.float32
    assert np.array_equal(LabelCompander(["m", "m", "flag"], 0.0)(y), y)


def test_companded_pretraining_reports_in_metres():
    cfg = PretrainConfig(**TINY_CFG)
    episodes = collect_frames(cfg, progress=False)
    plain = train_encoders(cfg, episodes, False).report["vision"]
    companded = train_encoders(
        PretrainConfig(**{**TINY_CFG, "label_symlog": 0.01}), episodes, False
    ).report["vision"]
    for name in ("peg_tip_x", "hole_y"):  # the same baseline (the labels' mean, in metres)
        assert companded[name]["baseline_rmse"] == pytest.approx(plain[name]["baseline_rmse"])
        assert companded[name]["rmse"] != plain[name]["rmse"]  # and a different fit


@pytest.mark.slow
def test_worker_processes_give_the_same_episodes():
    cfg = PretrainConfig(task="chip_pick", episodes=3, max_steps=15)
    one = collect_frames(cfg, progress=False)
    two = collect_frames(PretrainConfig(**{**cfg.__dict__, "workers": 2}), progress=False)
    for a, b in zip(one, two):
        assert np.array_equal(a["vision"], b["vision"])
        assert np.array_equal(a["camera0_rgb"], b["camera0_rgb"])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--task", "peg"], "invalid choice"),
        (["--task", "wipe", "--out", "/proc/no/enc.safetensors"], "cannot write"),
        (["--task", "wipe", "--out", "{tmp}"], "is a directory"),
        (["--task", "wipe", "--out", "{tmp}/e.safetensors", "--noise", "-1"], "--noise"),
        (["--task", "wipe", "--out", "{tmp}/e.safetensors", "--noise", "nan"], "--noise"),
        (["--task", "wipe", "--out", "{tmp}/e.safetensors", "--episodes", "0"], "--episodes"),
        (["--task", "wipe", "--out", "{tmp}/e.safetensors", "--episodes", "1"], "episodes=1"),
        (["--task", "wipe", "--out", "{tmp}/e.safetensors", "--epochs", "x"], "--epochs"),
        (["--task", "insertion", "--label-symlog", "-0.01"], "--label-symlog"),
        (["--task", "insertion", "--label-symlog", "nan"], "--label-symlog"),
        (["--task", "wipe", "--out", "{tmp}/e.safetensors", "--preset", "nope"], "unknown preset"),
        (["--task", "wipe", "--out", "{tmp}/e.safetensors", "policy.vision.depth=-1"], "depth"),
        (["--task", "wipe", "--noise-phases", "grasp"], "--noise-phases"),
        (["--task", "wipe", "--grasp-offset", "0.003"], "has no peg"),
        (["--task", "insertion", "--grasp-miss", "0.05"], "--grasp-miss=0.05"),
        (["--task", "insertion", "--hole-miss", "-0.01"], "--hole-miss=-0.01"),
        (["--task", "chip_pick", "--hole-miss", "0.01"], "has no hole"),
    ],
)
def test_cli_bad_input_is_one_line(argv, message, tmp_path, capsys):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "e.safetensors")]
    assert main(["pretrain", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
    assert not (tmp_path / "e.safetensors").exists()


@pytest.mark.parametrize(
    "argv, epochs",
    [
        (["--task", "chip_pick"], 16),
        (["--task", "wipe"], 4),
        (["--task", "chip_pick", "--epochs", "2"], 2),
        (["--task", "wipe", "--noise-phases", "free-space", "--balance-phases"], 4),
        (["--task", "insertion"], 16),
        (["--task", "insertion", "--noise-phases", "all", "--no-balance-phases"], 16),
    ],
)
def test_pretrain_takes_its_default_epochs_from_the_task_recipe(
    tmp_path, monkeypatch, argv, epochs
):
    """`gelfusion pretrain`: chip picking's recipe pretrains 16 epochs, a task without one the
    default 4, and --epochs wins over both."""
    import gelfusion.pretrain as module

    seen = []

    def stop(cfg, out, progress=True):
        seen.append(cfg)
        raise ConfigError("stopped before the simulation")

    monkeypatch.setattr(module, "pretrain", stop)
    assert main(["pretrain", *argv, "--out", str(tmp_path / "e.safetensors"), "--no-progress"]) == 2
    assert seen[0].epochs == epochs and seen[0].episodes == 60
    # the noise: the flags', else the recipe's (insertion: free space, 1 cm, balanced), else all
    gated = "free-space" in argv or argv == ["--task", "insertion"]
    assert seen[0].noise_phases == ("free_space" if gated else "all")
    assert seen[0].balance_phases == gated
    assert seen[0].noise == (0.01 if "insertion" in argv else 0.003)  # no --noise given
    assert seen[0].width_noise == pytest.approx(seen[0].noise / 3)
