"""The contract every registered task keeps, and its behaviour held to the recorded table.

For every task in `gelfusion.sim.TASKS`: the same seed gives the same first observation; the
observation matches the dataset schema; the scripted expert's outcome, failure mode, length,
first-observation hash and actions on every documented test scenario are exactly those in
`tests/fixtures/expert_behaviour.json` (recorded with `tests/fixtures/make_expert_behaviour.py`);
the phases and failure modes it reports are the registered ones. Episodes whose judge does not
read the images play without rendering (physics do not depend on it); the first observation of
each is still rendered and hashed.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from fixtures.make_expert_behaviour import TABLE, observation_sha256, play

from gelfusion import schema
from gelfusion.errors import SimError
from gelfusion.geometry import matrix_to_rot6d
from gelfusion.sim import CONTROL_HZ, TASKS, make_env
from gelfusion.sim.env import DOWN
from gelfusion.sim.tasks import task_module

BEHAVIOUR = json.loads(Path(TABLE).read_text())
# chip_pick's judge reads the GelSight force proxy from the rendered pads; the others do not.
JUDGED_FROM_IMAGES = {"chip_pick"}


@pytest.fixture(scope="module", params=list(TASKS))
def task(request):
    return TASKS[request.param]


@pytest.fixture(scope="module")
def rendered(task):
    env = make_env(task.name, size="small")
    yield env
    env.close()


def test_registration_names_every_part_of_the_task(task):
    module = task_module(task.name)
    assert isinstance(make_env(task.name, render=False).unwrapped, task.env_type())
    assert task.expert_factory() is module.Expert
    assert task.failure_modes == module.FAILURE_MODES and task.phases == module.PHASES
    assert len(task.test_scenarios()) == task.test_trials == len(BEHAVIOUR["tasks"][task.name])
    assert [sc.seed for sc in task.test_scenarios()] == [
        row["seed"] for row in BEHAVIOUR["tasks"][task.name]
    ]


def test_same_seed_gives_the_same_first_observation(task, rendered):
    a, _ = rendered.reset(seed=7)
    b, _ = rendered.reset(seed=8)
    c, _ = rendered.reset(seed=7)
    assert observation_sha256(a) == observation_sha256(c)
    assert observation_sha256(a) != observation_sha256(b)


def test_a_scenario_without_a_seed_plays_with_its_own_seed(task, rendered):
    sc = task.test_scenarios()[0]
    a, _ = rendered.reset(options={"scenario": sc})
    b, _ = rendered.reset(seed=sc.seed, options={"scenario": sc})
    assert observation_sha256(a) == observation_sha256(b)


def test_observation_matches_the_schema(task, rendered):
    obs, info = rendered.reset(seed=0)
    assert set(obs) == set(schema.IMAGE_KEYS) | set(schema.PROPRIO_KEYS)
    for key, value in obs.items():
        assert schema.SCHEMA[key].matches(value.shape, value.dtype), (key, value.shape)
    assert obs[schema.CAMERA].shape == (96, 96, 3) and obs[schema.GEL_LEFT].shape == (64, 64, 3)
    assert rendered.observation_space.contains(obs)
    assert rendered.unwrapped.config.control_hz == CONTROL_HZ
    assert info["phase"] == task.phases[0] and info["done"] is False and "success" not in info


def replay(task, rendered, privileged: bool) -> list[dict]:
    """The expert on every test scenario, as the table records it (physics without images where
    the judge does not read them; the first observation always rendered)."""
    physics = rendered if task.name in JUDGED_FROM_IMAGES else make_env(task.name, render=False)
    expert = task.expert_factory()(privileged_contact=privileged, seed=BEHAVIOUR["expert_seed"])
    rows = []
    for sc in task.test_scenarios():
        if physics is rendered:
            rows.append(play(rendered, expert, sc))
        else:
            obs, _ = rendered.reset(seed=sc.seed, options={"scenario": sc})
            rows.append({**play(physics, expert, sc), "first_obs_sha256": observation_sha256(obs)})
        outcome = physics.unwrapped.outcome
        assert outcome.phase in task.phases and outcome.failure_mode in (None, *task.failure_modes)
        assert outcome.phase == task.phases[-1] or not outcome.success  # success: the last phase
    return rows


def assert_same_behaviour(rows: list[dict], recorded: list[dict]) -> None:
    """Outcomes, lengths and first observations exactly; the actions' sums to 1e-3 (module doc
    of the fixture: contact physics differs in its last bits between CPUs)."""
    strip = [{k: v for k, v in r.items() if k != "actions_sum"} for r in rows]
    assert strip == [{k: v for k, v in r.items() if k != "actions_sum"} for r in recorded]
    for r, want in zip(rows, recorded, strict=True):
        np.testing.assert_allclose(r["actions_sum"], want["actions_sum"], rtol=0, atol=1e-3)


def test_expert_reproduces_the_recorded_behaviour_on_every_test_scenario(task, rendered):
    rows = replay(task, rendered, privileged=True)
    assert_same_behaviour(rows, BEHAVIOUR["tasks"][task.name])
    assert all(r["success"] for r in rows)  # the documented expert success on the test sets


@pytest.mark.slow
def test_vision_estimate_expert_reproduces_its_recorded_failures(task, rendered):
    rows = replay(task, rendered, privileged=False)
    assert_same_behaviour(rows, BEHAVIOUR["vision_tasks"][task.name])
    assert {r["failure_mode"] for r in rows} - {None} <= set(task.failure_modes)
    # each task needs touch: without it the expert succeeds clearly less often (README table)
    assert sum(r["success"] for r in rows) <= 0.8 * len(rows)


def test_a_policy_that_never_moves_fails_with_a_registered_failure_mode(task):
    env = make_env(task.name, render=False)
    obs, info = env.reset(seed=0)
    rot6d = np.asarray(matrix_to_rot6d(DOWN)).reshape(-1)
    action = np.r_[info["target_pos"], rot6d, obs[schema.GRIPPER]].astype(np.float32)
    phases = set()
    for _ in range(env.unwrapped.max_steps):
        obs, _, terminated, truncated, info = env.step(action)
        phases.add(info["phase"])
        if terminated or truncated:
            break
    assert phases <= set(task.phases)
    assert info["done"] and not info["success"]
    assert info["failure_mode"] in task.failure_modes


def test_an_episode_limit_given_to_make_env_replaces_the_tasks_own(task):
    default = make_env(task.name, render=False).unwrapped.max_steps
    for limit in (3, default + 50):  # longer too: gym.make alone cannot lengthen an episode
        env = make_env(task.name, render=False, max_episode_steps=limit)
        assert env.unwrapped.max_steps == limit
    obs, info = env.reset(seed=0)
    rot6d = np.asarray(matrix_to_rot6d(DOWN)).reshape(-1)
    action = np.r_[info["target_pos"], rot6d, obs[schema.GRIPPER]].astype(np.float32)
    env = make_env(task.name, render=False, max_episode_steps=3)
    env.reset(seed=0)
    truncated = [env.step(action)[3] for _ in range(3)]
    assert truncated == [False, False, True]


def test_reset_rejects_another_tasks_scenario(task):
    other = next(t for t in TASKS.values() if t.name != task.name).test_scenarios()[0]
    env = make_env(task.name, render=False)
    with pytest.raises(SimError, match="must be a Scenario of"):
        env.reset(options={"scenario": other})
