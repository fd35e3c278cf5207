"""CPU thread policy: OpenMP waits passively, the user's settings win, the governor yields cores."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from gelfusion import threads
from gelfusion.threads import ThreadGovernor, configure_cpu


def test_defaults_are_passive_and_one_thread_per_core(monkeypatch):
    monkeypatch.setattr(threads, "usable_cores", lambda: 2)
    env: dict[str, str] = {}
    policy = configure_cpu(env)
    assert env["OMP_WAIT_POLICY"] == "PASSIVE"
    assert env["OMP_NUM_THREADS"] == "2"
    assert policy.threads == 2 and policy.chosen
    assert "GELFUSION_ADAPTIVE_THREADS" not in env  # fixed threads: runs repeat exactly


def test_user_settings_win():
    env = {"OMP_NUM_THREADS": "3", "OMP_WAIT_POLICY": "ACTIVE"}
    policy = configure_cpu(env)
    assert env == {"OMP_NUM_THREADS": "3", "OMP_WAIT_POLICY": "ACTIVE"}
    assert policy.threads == 3 and not policy.chosen


def test_torch_honours_the_policy_in_a_fresh_process():
    """configure_cpu before `import torch` fixes torch's thread count (what the CLI relies on)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMP_", "GELFUSION_"))}
    code = (
        "import os\nfrom gelfusion.threads import configure_cpu, usable_cores\n"
        "p = configure_cpu()\nimport torch\n"
        "print(torch.get_num_threads(), usable_cores(), os.environ['OMP_WAIT_POLICY'])"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    ).stdout.split()
    assert out[0] == out[1] and out[2] == "PASSIVE"


class FakeProc:
    """/proc/stat and /proc/self/stat readings: others' busy time grows at `others` cores."""

    def __init__(self, monkeypatch):
        self.t, self.system, self.own, self.others = 0.0, 0, 0, 0.0
        hz = os.sysconf("SC_CLK_TCK")
        self.hz = hz
        monkeypatch.setattr(threads, "usable_cores", lambda: 2)
        monkeypatch.setattr(threads, "_system_busy_ticks", lambda: self.system)
        monkeypatch.setattr(threads, "_own_ticks", lambda: self.own)
        monkeypatch.setattr(threads.time, "monotonic", lambda: self.t)

    def advance(self, seconds: float, own_cores: float) -> None:
        self.t += seconds
        self.own += int(own_cores * seconds * self.hz)
        self.system += int((own_cores + self.others) * seconds * self.hz)


@pytest.fixture
def restore_threads():
    import torch

    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_governor_gives_a_core_to_a_busy_neighbour_and_takes_it_back(monkeypatch, restore_threads):
    import torch

    proc = FakeProc(monkeypatch)
    torch.set_num_threads(2)
    gov = ThreadGovernor(max_threads=2, interval_s=3.0, enabled=True)
    proc.advance(4.0, own_cores=2.0)  # alone: keeps both cores
    assert gov.step() == 2
    proc.others = 0.7  # a neighbour starts; it gets ~2/3 of a core beside 2 spinning threads
    proc.advance(4.0, own_cores=1.3)
    assert gov.step() == 1 and torch.get_num_threads() == 1
    proc.others = 1.0
    proc.advance(1.0, own_cores=1.0)  # within the interval: no new decision
    assert gov.step() == 1
    proc.advance(4.0, own_cores=1.0)
    assert gov.step() == 1
    proc.others = 0.1  # the neighbour has gone
    proc.advance(4.0, own_cores=1.0)
    assert gov.step() == 2 and torch.get_num_threads() == 2
    assert gov.changes == 2


def test_governor_disabled_never_changes_threads(monkeypatch, restore_threads):
    import torch

    proc = FakeProc(monkeypatch)
    torch.set_num_threads(2)
    gov = ThreadGovernor(max_threads=2, interval_s=1.0, enabled=False)
    proc.others = 2.0
    proc.advance(5.0, own_cores=0.5)
    assert gov.step() == 2 and torch.get_num_threads() == 2


def test_the_command_marks_its_own_count_and_its_children_inherit_it(monkeypatch):
    monkeypatch.setattr(threads, "usable_cores", lambda: 2)
    env: dict[str, str] = {}
    configure_cpu(env)
    assert env[threads.CHOSEN_ENV] == "1"
    child = dict(
        env
    )  # a DataLoader worker or an ablation job started with the parent's environment
    assert configure_cpu(child).chosen and child == env
    assert not configure_cpu({"OMP_NUM_THREADS": "2"}).chosen  # the user's


@pytest.fixture
def two_torch_threads(monkeypatch):
    import torch

    monkeypatch.setattr(threads, "usable_cores", lambda: 2)
    saved = torch.get_num_threads()
    torch.set_num_threads(2)
    yield torch
    torch.set_num_threads(saved)


def test_frozen_training_caches_at_every_core_then_steps_at_cpu_threads(
    tmp_path, monkeypatch, two_torch_threads
):
    """train.cpu_threads applies to the optimizer steps, after the feature cache used every core."""
    from test_frozen_encoders import make_frozen_trainer

    import gelfusion.train as train_module

    torch, seen, real = two_torch_threads, [], train_module.frame_feature_tables

    def recording(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return real(*args, **kwargs)

    monkeypatch.setattr(train_module, "frame_feature_tables", recording)
    monkeypatch.setenv(threads.CHOSEN_ENV, "1")
    trainer = make_frozen_trainer(tmp_path, ["train.cpu_threads=1"])
    step, stepped = trainer.train_step, []

    def recording_step(batch):
        stepped.append(torch.get_num_threads())
        return step(batch)

    trainer.train_step = recording_step
    try:
        assert seen == [2] and trainer.threads.max_threads == 1  # the governor never raises it
        trainer.fit()
        assert stepped == [1, 1, 1]
        assert torch.get_num_threads() == 2  # the process's count is given back at the end
    finally:
        trainer.close()


def test_a_users_thread_count_is_kept(tmp_path, monkeypatch, two_torch_threads):
    from test_frozen_encoders import make_frozen_trainer

    monkeypatch.delenv(threads.CHOSEN_ENV, raising=False)
    trainer = make_frozen_trainer(tmp_path, ["train.cpu_threads=1"])
    trainer.close()
    assert two_torch_threads.get_num_threads() == 2


@pytest.mark.parametrize("chosen", [True, False])
def test_a_policys_rollouts_run_at_its_cpu_threads_where_the_command_chose(
    tmp_path, monkeypatch, two_torch_threads, tiny_policy, chosen
):
    """The small size's rollouts are overhead-bound like its training steps: `gelfusion eval`
    runs them at the policy's train.cpu_threads, gives the count back, and keeps a user's."""
    import gelfusion.eval as eval_module
    from gelfusion.config import load_preset

    torch, seen = two_torch_threads, []

    class Stop(Exception):
        pass

    def recording(*args, **kwargs):
        seen.append(torch.get_num_threads())
        raise Stop

    if chosen:
        monkeypatch.setenv(threads.CHOSEN_ENV, "1")
    else:
        monkeypatch.delenv(threads.CHOSEN_ENV, raising=False)
    monkeypatch.setattr(eval_module, "run_trials", recording)
    saved = load_preset("gelfusion", "small", ["train.cpu_threads=1"])
    tiny_policy.save_pretrained(tmp_path / "policy", experiment_config=saved)
    spec = eval_module.AgentSpec(policy=str(tmp_path / "policy"))
    with pytest.raises(Stop):
        eval_module.evaluate("wipe", spec, tmp_path / "eval", trials=1, plot=False, progress=False)
    assert seen == ([1] if chosen else [2])
    assert torch.get_num_threads() == 2  # given back, even when the rollouts raised
