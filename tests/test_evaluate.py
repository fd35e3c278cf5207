"""Evaluation loop: known agents give known outcomes; results.json has the documented schema."""

import json

import numpy as np
import pytest

from gelfusion.errors import ConfigError
from gelfusion.eval import (
    AgentSpec,
    TrialResult,
    aggregate,
    evaluate,
    select_scenarios,
    wilson_interval,
)
from gelfusion.eval.report import trial_to_plot


def test_wilson_interval_matches_known_values():
    lo, hi = wilson_interval(10, 20)
    assert lo == pytest.approx(0.2993, abs=1e-3) and hi == pytest.approx(0.7007, abs=1e-3)
    lo0, hi0 = wilson_interval(0, 10)
    assert lo0 == 0.0 and hi0 == pytest.approx(0.2775, abs=1e-3)
    assert wilson_interval(20, 20)[1] == 1.0


def test_scenarios_default_to_the_documented_trial_counts():
    assert len(select_scenarios("wipe")) == 20
    assert len(select_scenarios("insertion")) == 20
    assert len(select_scenarios("chip_pick")) == 20


def test_expert_as_agent_succeeds_and_results_json_has_schema(tmp_path):
    res = evaluate("insertion", AgentSpec("expert"), tmp_path, trials=2, progress=False)
    data = json.loads((tmp_path / "results.json").read_text())
    for key in (
        "task",
        "trials",
        "success_rate",
        "failure_modes",
        "success_rate_ci95",
        "per_trial",
    ):
        assert key in data
    assert data["trials"] == 2 and res["success_rate"] == 1.0
    trial = data["per_trial"][0]
    for key in ("seed", "scenario", "success", "failure_mode", "steps", "forces", "attention"):
        assert key in trial
    assert any(v["max"] > 0 for v in trial["forces"].values()), "grasping must show pad force"
    # the expert goes through every phase of the task; the funnel counts both trials each time
    from gelfusion.sim import get_task

    assert trial["phase"] == get_task("insertion").phases[-1]
    assert data["phases_reached"] == dict.fromkeys(get_task("insertion").phases, 2)
    # the logged TCP path: one point after reset and one per step, and it reaches the peg
    path = np.asarray(trial["tcp_path"])
    assert path.shape == (trial["steps"] + 1, 4)
    peg = np.asarray(trial["scenario"]["peg_xy"]) * 1000.0
    assert np.linalg.norm(path[:, :2] - peg, axis=1).min() < 10.0, "the expert grasps the peg"
    assert path[0, 2] > 250 and path[:, 3].min() < path[0, 3], "starts high, closes on the peg"
    assert (tmp_path / "attention.png").stat().st_size > 0


def test_policy_that_never_moves_floats_on_the_wipe_task(tmp_path):
    res = evaluate("wipe", AgentSpec("hold"), tmp_path, trials=1, plot=False, progress=False)
    assert res["success_rate"] == 0.0
    assert res["failure_modes"]["floating"] == 1


def test_aggregate_counts_every_failure_mode_even_when_zero():
    t = TrialResult(0, {}, False, "broken", 5, {}, None)
    s = TrialResult(1, {}, True, None, 5, {}, None)
    agg = aggregate("chip_pick", [t, s], ("broken", "too_gentle"))
    assert agg["failure_modes"] == {"broken": 1, "too_gentle": 0}
    assert agg["success_rate"] == 0.5 and np.isclose(sum(agg["success_rate_ci95"]), 1.0)


def test_phases_reached_is_a_funnel_in_the_tasks_order():
    from gelfusion.eval.report import phases_reached

    phases = ("reach", "grasp", "transport", "insert")
    assert phases_reached(phases, ["grasp", "", "insert", "reach"]) == {
        "reach": 3,
        "grasp": 2,
        "transport": 1,
        "insert": 1,
    }
    with pytest.raises(ValueError, match="lift"):
        phases_reached(phases, ["lift"])


def test_policy_that_never_moves_never_gets_past_the_approach_of_the_wipe_task(tmp_path):
    res = evaluate("wipe", AgentSpec("hold"), tmp_path, trials=1, plot=False, progress=False)
    assert res["per_trial"][0]["phase"] == "approach"
    assert res["phases_reached"] == {"approach": 1, "contact": 0, "wipe": 0, "wiped": 0}


def test_the_plot_shows_the_first_success_that_touched_else_the_first_contact():
    def trial(seed, success, contact):
        return TrialResult(seed, {}, success, None, 3, {}, None, trace={"contact": contact})

    no_touch_success = trial(0, True, [0.0, 0.1, 0.2])
    touch_fail = trial(1, False, [0.0, 2.0, 3.0])
    touch_success = trial(2, True, [0.0, 0.0, 1.5])
    assert trial_to_plot([no_touch_success, touch_fail, touch_success]) is touch_success
    assert trial_to_plot([no_touch_success, touch_fail]) is touch_fail
    assert trial_to_plot([no_touch_success]) is no_touch_success


def test_an_agent_spec_is_checked_when_made_and_saved_with_the_results(tmp_path):
    with pytest.raises(ConfigError, match="agent kind 'expret' unknown; expected one of policy"):
        AgentSpec("expret")
    with pytest.raises(ConfigError, match="needs the exported policy directory"):
        AgentSpec("policy")
    res = evaluate(
        "wipe", AgentSpec("hold", seed=3), tmp_path, trials=1, plot=False, progress=False
    )
    assert res["agent"]["kind"] == "hold" and res["agent"]["seed"] == 3


def test_parallel_workers_give_the_same_trials_in_the_same_order(tmp_path):
    spec = AgentSpec("expert")
    one = evaluate("wipe", spec, tmp_path / "one", trials=2, plot=False, progress=False)
    two = evaluate("wipe", spec, tmp_path / "two", trials=2, workers=2, plot=False, progress=False)
    strip = [{k: v for k, v in t.items() if k != "video"} for t in one["per_trial"]]
    assert strip == [{k: v for k, v in t.items() if k != "video"} for t in two["per_trial"]]


def test_the_size_of_an_exported_policy_is_read_from_its_config(tmp_path, tiny_policy):
    from gelfusion.config import DEFAULT_SIZE, load_preset
    from gelfusion.eval import exported_config

    tiny_policy.save_pretrained(tmp_path / "bare")
    assert exported_config(tmp_path / "bare").size == DEFAULT_SIZE
    trained = load_preset("gelfusion", "paper", ["data.crop_ratio=0.9"])
    tiny_policy.save_pretrained(tmp_path / "paper", experiment_config=trained)
    saved = exported_config(tmp_path / "paper")
    assert (saved.size, saved.data.crop_ratio) == ("paper", 0.9)


def test_eval_command_runs_the_expert_without_a_progress_bar(tmp_path, capsys):
    from gelfusion.cli import main

    out = tmp_path / "eval"
    args = ["eval", "--agent", "expert", "--task", "chip_pick", "--trials", "1", "--out", str(out)]
    assert main([*args, "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert "eval chip_pick" not in captured.err  # the tqdm bar's label
    assert json.loads((out / "results.json").read_text())["successes"] == 1


def test_the_commands_default_executed_horizon_is_the_agents():
    from gelfusion.commands._args import EVAL_ACTION_STEPS

    assert AgentSpec.n_action_steps == EVAL_ACTION_STEPS


def _counting_agent(tiny_policy, monkeypatch, decay):
    """A PolicyAgent whose k-th prediction is the chunk that holds position (k, 0, 0) and width
    k mm at all 16 steps, so the executed action shows which chunks were averaged, and how."""
    import torch

    from gelfusion.eval import agents
    from gelfusion.geometry import axis_angle_to_rot6d

    monkeypatch.setattr(agents, "stack_observations", lambda *a, **k: {})
    calls = []
    rot6d = torch.as_tensor(axis_angle_to_rot6d(np.zeros(3)), dtype=torch.float32)

    def sample_actions(obs, num_samples, **kwargs):
        k = float(len(calls))
        calls.append(k)
        a = torch.cat([torch.tensor([k, 0.0, 0.0]), rot6d, torch.tensor([k / 1000])])
        return a.expand(1, num_samples, 16, 10)

    monkeypatch.setattr(tiny_policy, "sample_actions", sample_actions)
    agent = agents.PolicyAgent(tiny_policy, n_action_steps=1, temporal_ensemble=decay)
    agent.reset()
    return agent


def test_temporal_ensembling_executes_the_weighted_mean_of_the_overlapping_chunks(
    tiny_policy, monkeypatch
):
    agent = _counting_agent(tiny_policy, monkeypatch, decay=0.0)
    xs = [float(agent.plan([], {})[0, 0]) for _ in range(20)]
    # equal weights: step t averages the chunks of steps max(0, t - 15) .. t
    expected = [np.mean(np.arange(max(0, t - 15), t + 1)) for t in range(20)]
    np.testing.assert_allclose(xs, expected, atol=1e-5)
    # ACT's weights favour the oldest prediction: at step 3, exp(-k) over chunks 0..3
    agent = _counting_agent(tiny_policy, monkeypatch, decay=1.0)
    out = [agent.plan([], {}) for _ in range(4)][-1]
    w = np.exp(-np.arange(4.0))
    assert out.shape == (1, 10)
    np.testing.assert_allclose(out[0, 0], (w * np.arange(4)).sum() / w.sum(), atol=1e-5)
    np.testing.assert_allclose(out[0, 9], out[0, 0] / 1000, atol=1e-8)  # the width alike
    # a new episode starts a new schedule: nothing of the last episode's chunks is averaged in
    agent.reset()
    first = float(agent.plan([], {})[0, 0])
    assert first == 4.0  # the 5th prediction, alone


def test_temporal_ensembling_is_refused_with_more_than_one_action_per_chunk(
    tiny_policy, tmp_path, capsys
):
    from gelfusion.cli import main
    from gelfusion.eval.agents import PolicyAgent

    with pytest.raises(ConfigError, match="n_action_steps=3"):
        PolicyAgent(tiny_policy, n_action_steps=3, temporal_ensemble=0.1)
    with pytest.raises(ConfigError, match="decay >= 0"):
        PolicyAgent(tiny_policy, n_action_steps=1, temporal_ensemble=-0.5)
    out = tmp_path / "eval"
    args = ["eval", "--agent", "expert", "--task", "wipe", "--out", str(out)]
    assert main([*args, "--temporal-ensemble", "0.1", "--n-action-steps", "3"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--n-action-steps 3 with --temporal-ensemble" in err[0]
    assert main([*args, "--temporal-ensemble", "-1"]) == 2
    assert "must be a finite number >= 0" in capsys.readouterr().err
    assert not out.exists()  # refused before anything was rolled out or written


def test_drawn_chunks_the_agent_executes_the_one_the_others_and_its_last_plan_agree_with(
    tiny_policy, monkeypatch
):
    """Four candidates per prediction: at the first, three near x = 0 and one far; then two
    modes of two chunks each, one of them the continuation of what the agent had planned."""
    import torch

    from gelfusion.eval import agents
    from gelfusion.geometry import axis_angle_to_rot6d

    monkeypatch.setattr(agents, "stack_observations", lambda *a, **k: {})
    rot6d = torch.as_tensor(axis_angle_to_rot6d(np.zeros(3)), dtype=torch.float32)

    def chunk(x):  # (16, 10): x (m) at every step, then the planned x + step * 1 mm
        pos = torch.zeros(16, 3)
        pos[:, 0] = x + torch.arange(16) * 1e-3
        return torch.cat([pos, rot6d.expand(16, 6), torch.full((16, 1), 0.02)], -1)

    draws = iter(
        [
            [chunk(0.05), chunk(0.0), chunk(0.001), chunk(-0.001)],  # outlier first
            [chunk(0.030), chunk(0.031), chunk(0.004), chunk(0.0045)],  # 0.004: the plan goes on
        ]
    )
    monkeypatch.setattr(
        tiny_policy, "sample_actions", lambda obs, k, **kw: torch.stack(next(draws))[None]
    )
    agent = agents.PolicyAgent(tiny_policy, n_action_steps=4, samples=4)
    agent.reset()
    first = agent.plan([], {})
    assert first.shape == (4, 10)
    np.testing.assert_allclose(first[:, 0], [0.0, 0.001, 0.002, 0.003], atol=1e-6)  # the medoid
    second = agent.plan([], {})
    # the modes are equally dense; the one continuing the plan (x = 4 mm from here) is chosen
    np.testing.assert_allclose(second[0, 0], 0.004, atol=1e-6)
    with pytest.raises(ConfigError, match="samples=2 with temporal_ensemble"):
        agents.PolicyAgent(tiny_policy, n_action_steps=1, temporal_ensemble=0.1, samples=2)
    with pytest.raises(ConfigError, match="samples=0"):
        agents.PolicyAgent(tiny_policy, samples=0)


def test_eval_refuses_drawn_chunks_with_temporal_ensembling(tmp_path, capsys):
    from gelfusion.cli import main

    out = tmp_path / "eval"
    args = ["eval", "--agent", "expert", "--task", "wipe", "--out", str(out)]
    assert main([*args, "--temporal-ensemble", "0.1", "--samples", "4"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--samples 4 with --temporal-ensemble" in err[0]
    assert not out.exists()


@pytest.fixture(scope="module")
def wipe_store(tmp_path_factory):
    """Three collected wipe demonstrations (seed 0)."""
    from gelfusion import collect as collect_lib

    out = tmp_path_factory.mktemp("store") / "w.zarr"
    collect_lib.collect("wipe", out, episodes=3, seed=0, progress=False)
    return out


def test_training_scenarios_are_the_stores_episodes_not_a_fresh_plan(wipe_store):
    from gelfusion.collect import store_scenarios
    from gelfusion.data.episodes import EpisodeStore

    stored = store_scenarios(EpisodeStore(wipe_store))
    assert select_scenarios("wipe", "train", store=wipe_store) == stored
    assert select_scenarios("wipe", "train", trials=2, store=wipe_store) == stored[:2]
    # a plan of two is not the three-episode store's first two: the plan depends on its length
    assert select_scenarios("wipe", "train", trials=2) != stored[:2]


def test_a_policys_split_divides_its_stores_scenarios_into_train_and_val(wipe_store):
    from gelfusion.collect import store_scenarios
    from gelfusion.data.dataset import split_episodes
    from gelfusion.data.episodes import EpisodeStore

    stored = store_scenarios(EpisodeStore(wipe_store))
    held_out = split_episodes(3, 0.34, 1)
    train = select_scenarios("wipe", "train", store=wipe_store, split=(0.34, 1))
    val = select_scenarios("wipe", "val", store=wipe_store, split=(0.34, 1))
    assert len(val) == 1 and val == [s for s, h in zip(stored, held_out) if h]
    assert train == [s for s, h in zip(stored, held_out) if not h]
    with pytest.raises(ConfigError, match="no validation episodes of .*w.zarr"):
        select_scenarios("wipe", "val", store=wipe_store)  # no split: nothing was held out
    with pytest.raises(ConfigError, match="needs the store a policy was trained on"):
        select_scenarios("wipe", "val")


def test_eval_replays_the_policys_own_training_store_and_refuses_a_missing_one(
    tmp_path, tiny_policy, wipe_store
):
    import argparse
    import shutil

    from gelfusion.commands.eval import scenario_store
    from gelfusion.config import load_preset

    store = tmp_path / "w.zarr"
    shutil.copytree(wipe_store, store)
    trained = load_preset(
        "gelfusion", "small", [f"data.store={store}", "data.val_ratio=0.34", "data.seed=1"]
    )
    tiny_policy.save_pretrained(tmp_path / "policy", experiment_config=trained)
    policy = str(tmp_path / "policy")

    def args(scenarios, data=None):
        return argparse.Namespace(scenarios=scenarios, data=data)

    assert scenario_store(args("train"), policy) == (str(store.resolve()), (0.34, 1))
    assert scenario_store(args("val", str(store)), policy) == (str(store.resolve()), (0.34, 1))
    assert scenario_store(args("train", str(wipe_store)), policy) == (str(wipe_store), None)
    assert scenario_store(args("test"), policy) == (None, None)
    with pytest.raises(ConfigError, match="only with --scenarios train or val"):
        scenario_store(args("test", str(store)), policy)
    with pytest.raises(ConfigError, match="--data .*nowhere.zarr: no such store"):
        scenario_store(args("train", str(tmp_path / "nowhere.zarr")), policy)
    shutil.rmtree(store)
    with pytest.raises(ConfigError, match="training store .*w.zarr is not there; pass --data"):
        scenario_store(args("train"), policy)


def test_eval_command_rolls_the_expert_out_on_a_stores_episodes(tmp_path, wipe_store):
    from gelfusion.cli import main
    from gelfusion.collect import store_scenarios
    from gelfusion.data.episodes import EpisodeStore

    out = tmp_path / "eval"
    args = ["eval", "--agent", "expert", "--task", "wipe", "--scenarios", "train"]
    args += ["--data", str(wipe_store), "--trials", "1", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    data = json.loads((out / "results.json").read_text())
    first = store_scenarios(EpisodeStore(wipe_store))[0]
    assert data["store"] == str(wipe_store.resolve()) and data["per_trial"][0]["seed"] == first.seed
    assert data["per_trial"][0]["scenario"]["board_height"] == pytest.approx(first.board_height)


def test_a_policy_that_reads_more_pixels_than_the_size_renders_is_given_them(tmp_path):
    """The wrist camera renders at a policy's camera_shape where it is larger than the size's
    (never an upsampled 96 px frame); smaller policies read the size's frames resized down."""
    import unittest.mock as mock

    from conftest import TINY, make_policy

    import gelfusion.eval as eval_lib
    from gelfusion.config import wrist_render_size

    assert wrist_render_size("small", (96, 96)) is None
    assert wrist_render_size("small", (32, 32)) is None
    assert wrist_render_size("small", (160, 160)) == (160, 160)
    assert wrist_render_size("paper", (160, 160)) is None
    wide = make_policy("vision_only", "small", [*TINY, "policy.camera_shape=[112,112]"])
    wide.save_pretrained(tmp_path / "wide")
    make_policy("vision_only", "small", TINY).save_pretrained(tmp_path / "tiny")
    assert AgentSpec("policy", str(tmp_path / "wide")).camera_size("small") == (112, 112)
    assert AgentSpec("policy", str(tmp_path / "tiny")).camera_size("small") is None
    assert AgentSpec("expert").camera_size("small") is None
    seen = []

    def observe(env, agent, seed, scenario, video_path=None):
        obs, info = env.reset(seed=seed)
        seen.append((obs["camera0_rgb"].shape, agent.plan([obs, obs], info).shape))

    with mock.patch.object(eval_lib, "run_trial", observe):
        wide_spec = AgentSpec("policy", str(tmp_path / "wide"))
        eval_lib.run_trials("wipe", "small", wide_spec, [(0, 0, None, None)])
    assert seen == [((112, 112, 3), (6, 10))]
