"""`gelfusion dagger`: a policy's rollouts taken over by the expert at the task's gates, stored."""

from __future__ import annotations

import numpy as np
import pytest

from gelfusion import collect as collect_lib
from gelfusion import dagger as dagger_lib
from gelfusion import schema
from gelfusion.cli import main
from gelfusion.data.episodes import EpisodeStore
from gelfusion.errors import ConfigError, DatasetError
from gelfusion.eval.agents import AgentSpec, ExpertAgent, hold_action
from gelfusion.sim import make_env
from gelfusion.sim.tasks import insertion
from gelfusion.sim.tasks.insertion.expert import OPEN_WIDTH
from gelfusion.sim.tasks.insertion.gates import Hover, OffPegClose, OpenPush, OverHole, RimPress
from gelfusion.sim.tasks.insertion.scene import BOX_TOP

VISION = AgentSpec(kind="expert_vision")  # presses on the rim until the slip shows: the rim gate


class OffsetGrasp(ExpertAgent):
    """The privileged expert with its grasp point moved off the peg: a policy that closes beside it."""

    def __init__(self, env, offset):
        super().__init__("insertion", env)
        self.offset = np.asarray(offset, dtype=float)

    def reset(self) -> None:
        super().reset()
        self.expert.grasp_xy = self.expert.grasp_xy + self.offset
        self.expert.descent_xy = self.expert.grasp_xy.copy()  # it comes down there, too


class Stall(ExpertAgent):
    """The privileged expert that carries the peg over the hole and never lowers it below 25 mm
    over the box: a policy that hovers there until the time runs out."""

    def plan(self, history, info):
        action = super().plan(history, info)
        if self.expert.phase in ("lower", "shift", "align", "insert"):
            tcp_over_tip = history[-1][schema.EEF_POS][2] - info["peg_tip"][2]
            action[0, 2] = max(action[0, 2], BOX_TOP + 0.025 + tcp_over_tip)
        return action


def _gated(agent, env, scenario, gates):
    expert = insertion.Expert(privileged_contact=True, seed=1)
    return dagger_lib.gated_episode(env, agent, expert, gates, scenario, insertion.MAX_STEPS)


@pytest.fixture(scope="module")
def env():
    e = make_env("insertion", max_episode_steps=2 * insertion.MAX_STEPS)
    yield e
    e.close()


def test_a_close_beside_the_peg_is_taken_over_and_the_expert_grasps_again(env):
    sc = insertion.train_scenarios(1, seed=0)[0]
    episode, (gate, result) = _gated(
        OffsetGrasp(env.unwrapped, [0.010, 0.0]), env, sc, [OffPegClose()]
    )
    assert (gate, result) == ("grasp", "expert success")
    # the recording starts where the policy was about to close: the expert re-opens and re-grasps
    assert episode[schema.ACTION][0, 9] == pytest.approx(OPEN_WIDTH)
    start = episode[schema.EEF_POS][0]
    assert start[2] < 0.09  # down at the peg, not at the start pose 30 cm up
    widths = episode[schema.ACTION][:, 9]
    assert (widths < OPEN_WIDTH).any() and episode[schema.EEF_POS][-1][2] > start[2]


def test_a_close_on_the_peg_is_left_to_the_policy(env):
    sc = insertion.train_scenarios(1, seed=0)[0]
    episode, (gate, result) = _gated(
        OffsetGrasp(env.unwrapped, [0.002, 0.0]), env, sc, [OffPegClose()]
    )
    assert episode is None and gate is None and result == "policy success"


def test_a_finger_landing_on_the_peg_is_taken_over(env):
    sc = insertion.train_scenarios(1, seed=0)[0]
    on_top = OffsetGrasp(env.unwrapped, [0.0, 0.015])  # a finger comes down on the peg's top
    episode, (gate, result) = _gated(on_top, env, sc, [OpenPush(), OffPegClose()])
    assert (gate, result) == ("knock", "expert success")
    # without that gate nothing fires: it presses on the peg until the time runs out
    episode, (gate, result) = _gated(on_top, env, sc, [OffPegClose()])
    assert episode is None and result == "policy timeout"


def test_a_take_over_grasps_the_peg_where_it_stands_now(env):
    sc = insertion.train_scenarios(1, seed=0)[0]
    obs, info = env.reset(seed=sc.seed, options={"scenario": sc})
    moved = np.asarray(sc.peg_xy) + [0.012, -0.008]
    env.unwrapped.set_free_body_pose("peg", (*moved, insertion.scene.PEG_HALF_LENGTH + 1e-4))
    obs, *_, info = env.step(hold_action(obs))
    expert = insertion.Expert(privileged_contact=True, seed=1)
    expert.take_over(env.unwrapped, info)
    assert np.linalg.norm(expert.grasp_xy - moved) < 0.002 and expert.phase == "approach"


def test_pressing_on_the_rim_is_taken_over_with_a_back_off(env):
    sc = insertion.train_scenarios(3, seed=0, contact_fraction=1.0)[0]
    agent = VISION.build("insertion", env)
    episode, (gate, result) = _gated(agent, env, sc, [OffPegClose(), RimPress(steps=2)])
    assert (gate, result) == ("rim", "expert success")
    z = episode[schema.ACTION][:, 2]
    assert z[0] > episode[schema.EEF_POS][0][2]  # the first expert action lifts off the rim
    assert len(z) < 80  # back off, shift, insert, release: not a whole demonstration
    # Without the gate the same agent keeps pressing until the force limit fails it.
    agent.reset()
    episode, (gate, result) = _gated(agent, env, sc, [OffPegClose()])
    assert episode is None and result == "policy continuous_collision"


def test_the_hole_gate_takes_over_before_the_rim_and_puts_the_tip_over_the_hole(env):
    # A contact-corrected scenario: the demonstrator's visual estimate of the hole is off, so it
    # would land the tip on the rim. The gate fires as the tip comes down over the hole, before
    # any press, and the expert's next actions (after one step of backing off) move the TCP by
    # the estimate's error.
    sc = insertion.train_scenarios(3, seed=0, contact_fraction=1.0)[0]
    assert np.linalg.norm(sc.align_error) > 0.002
    agent = ExpertAgent("insertion", env.unwrapped)
    episode, (gate, result) = _gated(agent, env, sc, [RimPress(steps=2), OverHole()])
    assert (gate, result) == ("hole", "expert success")
    shift = episode[schema.ACTION][2, :2] - episode[schema.EEF_POS][0, :2]
    np.testing.assert_allclose(shift, -np.asarray(sc.align_error), atol=0.0015)
    assert len(episode[schema.ACTION]) < 60  # align, insert, release: not a whole demonstration
    # the rim gate alone waits for the press, which comes later
    agent.reset()
    _, (gate, _) = _gated(agent, env, sc, [RimPress(steps=2)])
    assert gate == "rim"


def test_the_hole_gate_is_opt_in(tmp_path):
    kwargs = dict(contact_fraction=1.0, progress=False)
    s = dagger_lib.dagger("insertion", VISION, tmp_path / "a.zarr", 1, **kwargs)
    with EpisodeStore(tmp_path / "a.zarr") as store:
        assert "hole" not in store.root.attrs[dagger_lib.RECORD_KEY]["gates"]
    assert "hole" not in {gate for gate, _ in s["outcomes"]}


def test_dagger_appends_to_a_copy_of_the_base_and_resumes_after_the_last_slot(tmp_path):
    base = tmp_path / "demos.zarr"
    collect_lib.collect("insertion", base, episodes=1, seed=0, progress=False)
    out = tmp_path / "aggregated.zarr"
    kwargs = dict(base=base, seed=0, gates=("rim",), contact_fraction=1.0, progress=False)
    s = dagger_lib.dagger("insertion", VISION, out, 2, **kwargs)
    assert s["outcomes"] == {("rim", "expert success"): 2} and s["episodes"] == 3
    with EpisodeStore(base) as b:
        assert b.n_episodes == 1  # the base is never written
    with EpisodeStore(out) as store:
        assert [store.episode_meta(i)["source"] for i in range(3)] == [
            "sim-expert",
            "dagger:rim:0",
            "dagger:rim:1",
        ]
        first = store.get_episode(1)[schema.ACTION]
    again = dagger_lib.dagger("insertion", VISION, out, 3, **kwargs)
    assert again["resumed_at"] == 2 and again["slots"] == 1 and again["episodes"] == 4
    with EpisodeStore(out) as store:
        np.testing.assert_array_equal(store.get_episode(1)[schema.ACTION], first)
        # each take-over's scenario, from the plan of the call that played its slot
        scenarios = collect_lib.store_scenarios(store, task="insertion")
        assert [sc.seed for sc in scenarios] == [store.episode_meta(i)["seed"] for i in range(4)]
        assert scenarios[1] == insertion.train_scenarios(2, seed=0, contact_fraction=1.0)[0]
        assert scenarios[3] == insertion.train_scenarios(3, seed=0, contact_fraction=1.0)[2]
    # a run on top of that output (another gate set or seed) plays its own slots from 0: the
    # take-overs its base holds are not its own
    chained = tmp_path / "chained.zarr"
    s = dagger_lib.dagger("insertion", VISION, chained, 2, **{**kwargs, "base": out, "seed": 1})
    assert s["resumed_at"] == 0 and s["slots"] == 2 and s["episodes"] == 6
    again = dagger_lib.dagger("insertion", VISION, chained, 2, **{**kwargs, "base": out, "seed": 1})
    assert again["resumed_at"] == 2 and again["slots"] == 0 and again["episodes"] == 6
    # the base's take-overs read back from the base run's plans, the chained run's from its own
    with EpisodeStore(chained) as store:
        scenarios = collect_lib.store_scenarios(store, task="insertion")
        assert [sc.seed for sc in scenarios] == [store.episode_meta(i)["seed"] for i in range(6)]
        assert scenarios[3] == insertion.train_scenarios(3, seed=0, contact_fraction=1.0)[2]
        assert scenarios[5] == insertion.train_scenarios(2, seed=1, contact_fraction=1.0)[1]


def test_two_workers_store_the_same_episodes_in_slot_order(tmp_path):
    kwargs = dict(gates=("rim",), contact_fraction=1.0, progress=False)
    one = dagger_lib.dagger("insertion", VISION, tmp_path / "one.zarr", 3, **kwargs)
    two = dagger_lib.dagger("insertion", VISION, tmp_path / "two.zarr", 3, workers=2, **kwargs)
    assert one["outcomes"] == two["outcomes"]
    with EpisodeStore(tmp_path / "one.zarr") as a, EpisodeStore(tmp_path / "two.zarr") as b:
        assert a.n_episodes == b.n_episodes == 3
        for i in range(3):
            assert a.episode_meta(i) == b.episode_meta(i)
            np.testing.assert_array_equal(
                a.get_episode(i)[schema.ACTION], b.get_episode(i)[schema.ACTION]
            )


def test_dagger_refuses_what_it_cannot_do_in_one_line(tmp_path):
    with pytest.raises(ConfigError, match="'wipe' has no take-over gates"):
        dagger_lib.dagger("wipe", VISION, tmp_path / "w.zarr", 1, progress=False)
    with pytest.raises(ConfigError, match="--gates rims: expected some of grasp, knock, rim"):
        dagger_lib.dagger("insertion", VISION, tmp_path / "i.zarr", 1, gates=("rims",))
    with pytest.raises(ConfigError, match="--rim-steps=0"):
        dagger_lib.dagger("insertion", VISION, tmp_path / "i.zarr", 1, rim_steps=0)
    demos = tmp_path / "wipe.zarr"
    collect_lib.collect("wipe", demos, episodes=1, seed=0, progress=False)
    with pytest.raises(DatasetError, match="not written by gelfusion dagger; give it as --base"):
        dagger_lib.dagger("insertion", VISION, demos, 1, progress=False)
    with pytest.raises(DatasetError, match="collected for task 'wipe'"):
        dagger_lib.dagger("insertion", VISION, tmp_path / "o.zarr", 1, base=demos, progress=False)
    assert not (tmp_path / "o.zarr").exists() and not (tmp_path / "i.zarr").exists()
    out = tmp_path / "d.zarr"
    dagger_lib.dagger(
        "insertion", VISION, out, 1, gates=("rim",), contact_fraction=1.0, progress=False
    )
    with pytest.raises(DatasetError, match="written with"):
        dagger_lib.dagger("insertion", VISION, out, 2, gates=("rim",), seed=1, progress=False)


def test_a_base_rendered_at_another_camera_size_than_the_take_overs_is_refused(tmp_path):
    """Take-overs render the wrist at the policy's size: a base of other frames would mix two
    image sizes in one store, so it is refused before anything is copied."""
    base = tmp_path / "demos.zarr"
    collect_lib.collect("insertion", base, episodes=1, seed=0, progress=False, camera_size=(40, 56))
    with pytest.raises(DatasetError, match="wrist frames are 40x56 px, the take-overs' would be"):
        dagger_lib.dagger("insertion", VISION, tmp_path / "o.zarr", 1, base=base, progress=False)
    assert not (tmp_path / "o.zarr").exists()


def test_cli_prints_the_gates_table_and_refuses_a_task_without_gates(tmp_path, capsys):
    out = tmp_path / "d.zarr"
    argv = ["dagger", "--task", "insertion", "--agent", "expert_vision", "--slots", "1"]
    rc = main([*argv, "--contact-fraction", "1.0", "--out", str(out), "--no-progress"])
    text = capsys.readouterr().out
    assert rc == 0 and "rim      expert success" in text and "1 episodes" in text
    rc = main(
        ["dagger", "--task", "wipe", "--agent", "expert_vision", "--out", str(tmp_path / "w")]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "has no take-over gates" in err and len(err.strip().splitlines()) == 1
    assert main(["dagger", "--task", "insertion", "--out", str(tmp_path / "p")]) == 2
    assert "--policy is required" in capsys.readouterr().err


def test_a_peg_stalled_beside_the_hole_is_taken_over_and_the_expert_inserts(env):
    sc = insertion.train_scenarios(1, seed=0)[0]
    episode, (gate, result) = _gated(Stall("insertion", env.unwrapped), env, sc, [Hover(steps=20)])
    assert (gate, result) == ("hover", "expert success")
    tcp = episode[schema.EEF_POS]
    assert tcp[0, 2] > tcp[:, 2].min() + 0.02  # the recording starts up there and comes down
    # without the gate the stalled peg hangs there until the time runs out
    episode, (gate, result) = _gated(Stall("insertion", env.unwrapped), env, sc, [RimPress()])
    assert episode is None and result == "policy timeout"
    # the expert itself, lowering and inserting, never stalls long enough to fire it
    for sc in insertion.train_scenarios(4, seed=1, contact_fraction=0.5):
        agent = ExpertAgent("insertion", env.unwrapped)
        assert _gated(agent, env, sc, [Hover(steps=20)])[1] == (None, "policy success")
