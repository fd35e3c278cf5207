"""`gelfusion ablate` resumes (finished variants are skipped after a kill) and `gelfusion demo`
runs end to end, both at a tiny network size."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from gelfusion.cli import main
from gelfusion.commands.demo import TINY_OVERRIDES
from gelfusion.errors import ConfigError
from gelfusion.models.encoder_file import read_encoders

TINY_TRAIN = [*TINY_OVERRIDES, "train.batch_size=8", "train.warmup_steps=1", "data.val_ratio=0.0"]


def _ablate_cmd(work, out, variants):
    return [
        sys.executable,
        "-m",
        "gelfusion",
        "ablate",
        "--task",
        "chip_pick",
        "--demos",
        "2",
        "--trials",
        "1",
        "--steps",
        "3",
        "--work",
        str(work),
        "--out",
        str(out),
        "--no-progress",
        "--train-trials",
        "1",
        "--pretrain-episodes",
        "2",
        "--pretrain-epochs",
        "1",
        "--variants",
        *variants,
        *TINY_TRAIN,
    ]


def test_ablate_killed_and_rerun_skips_finished_variants(tmp_path):
    work, out = tmp_path / "work", tmp_path / "out"
    variants = ["gelfusion", "vision_only"]
    first = work / "gelfusion" / "seed0" / "eval" / "results.json"
    proc = subprocess.Popen(
        _ablate_cmd(work, out, variants),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.time() + 600
        while not first.exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.2)
        assert first.exists(), "the first variant never finished"
        os.killpg(proc.pid, signal.SIGKILL)  # mid-way through the second variant (or just after)
    finally:
        proc.wait()
    stamp = first.stat().st_mtime_ns
    (encoders,) = (work / "encoders").iterdir()  # one file for both variants
    assert encoders.suffix == ".safetensors"
    encoders_stamp = encoders.stat().st_mtime_ns
    done = subprocess.run(
        _ablate_cmd(work, out, variants), capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert first.stat().st_mtime_ns == stamp, "a finished variant was evaluated again"
    assert encoders.stat().st_mtime_ns == encoders_stamp, "the encoders were pretrained again"
    assert list((work / "encoders").iterdir()) == [encoders]
    # a separate invocation for one variant (a parallel process) finds the same file
    from gelfusion.ablation import pretrained_encoders

    files = pretrained_encoders(
        "chip_pick", "small", ("vision_only",), work, TINY_TRAIN, 2, 1, 1, False
    )
    assert files == {"vision_only": encoders}
    assert encoders.stat().st_mtime_ns == encoders_stamp
    # another pretraining schedule is another file, never the stale one
    longer = pretrained_encoders(
        "chip_pick", "small", ("vision_only",), work, TINY_TRAIN, 2, 2, 1, False
    )
    assert longer["vision_only"] != encoders and longer["vision_only"].is_file()
    assert read_encoders(longer["vision_only"])[2]["steps"] > read_encoders(encoders)[2]["steps"]
    for variant in variants:  # every variant trained its head on the shared, frozen encoders
        saved = json.loads((work / variant / "seed0" / "policy" / "config.json").read_text())
        assert saved["policy"]["freeze_encoders"] is True
        assert saved["policy"]["encoders"] == str(encoders.resolve())
    rows = json.loads((out / "ablation.json").read_text())
    assert [r["variant"] for r in rows] == variants
    for r in rows:
        assert {"variant", "trials", "success_rate", "failure_modes"} <= set(r)
        assert r["trials"] == 1
    assert (out / "ablation.png").stat().st_size > 0
    assert "| gelfusion |" in (out / "ablation.md").read_text()
    assert all(r["own_episodes"]["trials"] == 1 for r in rows)  # the over-fit check, each run
    # the report's wall time is both invocations', the killed one's included
    ledger = json.loads((work / "wall_time.json").read_text())
    assert len(ledger) == 2 and all(v > 0 for v in ledger.values())
    total = re.search(
        r"wall time \(min\): ([\d.]+) over 2 invocation", (out / "ablation.md").read_text()
    )
    assert total and float(total[1]) == pytest.approx(sum(ledger.values()), abs=0.06)


def test_wall_clock_adds_up_invocations_and_refuses_a_damaged_record(tmp_path):
    from gelfusion.ablation import WallClock

    (tmp_path / "wall_time.json").write_text(json.dumps({"earlier": 30.0}))
    minutes, total, n = WallClock(tmp_path).record()
    assert n == 2 and total == pytest.approx(30.0 + minutes)
    assert WallClock(tmp_path).record()[2] == 3  # each invocation its own entry
    (tmp_path / "wall_time.json").write_text('{"earlier": "half an hour"}')
    with pytest.raises(ConfigError, match="wall_time.json: not a wall-time record"):
        WallClock(tmp_path).record()
    assert json.loads((tmp_path / "wall_time.json").read_text()) == {"earlier": "half an hour"}


def test_the_study_pretrains_with_the_task_recipes_noise(tmp_path, monkeypatch):
    """Insertion's recipe pretrains with 1 cm bursts in free space, phases balanced; chip picking
    keeps the defaults, and its file keeps the name it had before recipes could set noise."""
    import gelfusion.ablation as ablation

    seen = []
    monkeypatch.setattr(ablation, "pretrain", lambda cfg, path, progress: seen.append((cfg, path)))
    for task in ("insertion", "chip_pick"):
        ablation.pretrained_encoders(
            task, "small", ("vision_only",), tmp_path, TINY_TRAIN, 2, 1, 1, False
        )
    (ins, _), (chip, chip_path) = seen
    assert (ins.noise, ins.noise_phases, ins.balance_phases) == (0.01, "free_space", True)
    assert ins.width_noise == pytest.approx(0.01 / 3)
    assert (chip.noise, chip.noise_phases, chip.balance_phases) == (0.003, "all", False)
    monkeypatch.setattr(ablation, "noise_recipe", lambda task, size: {})  # as before recipes
    ablation.pretrained_encoders(
        "chip_pick", "small", ("vision_only",), tmp_path, TINY_TRAIN, 2, 1, 1, False
    )
    assert seen[-1][1] == chip_path


def test_ablate_rejects_unknown_variant(tmp_path, capsys):
    code = main(["ablate", "--task", "wipe", "--variants", "gelfusoin", "--work", str(tmp_path)])
    assert code == 2
    assert "gelfusoin" in capsys.readouterr().err


def test_demo_runs_end_to_end_at_tiny_size(tmp_path, capsys):
    code = main(
        [
            "demo",
            "--tiny",
            "--episodes",
            "2",
            "--steps",
            "3",
            "--trials",
            "1",
            "--pretrain-episodes",
            "2",
            "--pretrain-epochs",
            "1",
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "not the paper's result" in text
    # each stage's time is reported, and they add up to the total
    total, breakdown = re.search(r"done in ([\d.]+) min \((.*)\)", text).groups()
    stages = dict(re.findall(r"([a-z ]+) ([\d.]+)", breakdown))
    assert [s.strip() for s in stages] == [
        "collection",
        "pretraining",
        "head training",
        "evaluation",
    ]
    assert abs(sum(map(float, stages.values())) - float(total)) <= 0.25
    res = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert res["task"] == "wipe" and res["trials"] == 1
    assert res["agent"]["n_action_steps"] == 4  # the demo's executed horizon, not eval's 6
    assert (tmp_path / "eval" / "attention.png").is_file()
    assert list((tmp_path / "videos").glob("*.mp4"))
    saved = json.loads((tmp_path / "run" / "policy" / "config.json").read_text())
    assert saved["policy"]["freeze_encoders"] and (tmp_path / "encoders.safetensors").is_file()


def _tiny_study(tmp_path, seeds: int = 1) -> dict:
    """`ablate` keyword arguments of a seconds-long study (2 demos, 2 steps, 1 trial)."""
    return dict(
        demos=2,
        seeds=seeds,
        work_dir=tmp_path / "work",
        out_dir=tmp_path / "out",
        overrides=[*TINY_TRAIN, "train.max_steps=2"],
        trials=1,
        progress=False,
        encoders="preset",
    )


def test_ablate_calls_the_library_in_process_never_the_cli(tmp_path, monkeypatch):
    from gelfusion import ablation

    collected, real_collect = [], ablation.collect
    real_run = subprocess.run

    def no_cli(cmd, *args, **kwargs):
        assert "gelfusion" not in cmd[:3] and "-m" not in cmd, f"the CLI was run: {cmd}"
        return real_run(cmd, *args, **kwargs)

    def spy(task, store, demos, **kwargs):
        collected.append((task, demos, os.getpid()))
        return real_collect(task, store, demos, **kwargs)

    monkeypatch.setattr(ablation, "collect", spy)
    monkeypatch.setattr(ablation.subprocess, "run", no_cli)
    rows = ablation.ablate("chip_pick", variants=("vision_only",), **_tiny_study(tmp_path))
    assert collected == [("chip_pick", 2, os.getpid())]
    assert [r["variant"] for r in rows] == ["vision_only"] and rows[0]["trials"] == 1
    assert json.loads((tmp_path / "out" / "ablation.json").read_text())[0]["trials"] == 1
    # the task's recipe (presets/tasks/chip_pick_small.yaml) reaches the run, under the overrides
    from gelfusion.config import load_config

    run = load_config(tmp_path / "work" / "vision_only" / "seed0" / "config.yaml")
    assert run.task == "chip_pick" and run.policy.gripper_symlog == 0.0005
    assert run.policy.fusion.type == "none" and run.train.max_steps == 2


def test_ablate_with_two_jobs_runs_each_seed_in_its_own_single_threaded_process(tmp_path):
    """`jobs=2`: every variant x seed trains and evaluates in a worker process with one torch
    thread; the report has every row, in the order of the variants, like a one-job study."""
    from gelfusion import ablation

    kwargs = _tiny_study(tmp_path)
    rows = ablation.ablate("chip_pick", variants=("vision_only", "no_dynamic"), jobs=2, **kwargs)
    assert [r["variant"] for r in rows] == ["vision_only", "no_dynamic"]
    assert all(r["seeds"] == 1 and r["trials"] == 1 for r in rows)
    report = (tmp_path / "out" / "ablation.md").read_text()
    assert "parallel jobs: 2" in report
    for variant in ("vision_only", "no_dynamic"):
        timing = json.loads((tmp_path / "work" / variant / "seed0" / "timing.json").read_text())
        assert timing["torch_threads"] == 1 and timing["pid"] != os.getpid()
    # a rerun finds every result and reruns nothing
    again = ablation.ablate("chip_pick", variants=("vision_only", "no_dynamic"), jobs=2, **kwargs)
    assert again == rows


def test_ablate_at_a_new_executed_horizon_evaluates_the_trained_runs_again(tmp_path, monkeypatch):
    """`n_action_steps`: the report and results.json say how many actions each chunk executed; a
    finished study asked for another horizon re-evaluates the same policies without retraining."""
    from gelfusion import ablation

    kwargs = _tiny_study(tmp_path)
    first = ablation.ablate("chip_pick", variants=("vision_only",), **kwargs)
    run = tmp_path / "work" / "vision_only" / "seed0"
    weights = (run / "policy" / "model.safetensors").read_bytes()
    monkeypatch.setattr(ablation, "train", lambda *a, **k: pytest.fail("retrained"))
    rows = ablation.ablate("chip_pick", variants=("vision_only",), n_action_steps=2, **kwargs)
    assert rows[0]["trials"] == first[0]["trials"] == 1
    assert json.loads((run / "eval" / "results.json").read_text())["agent"]["n_action_steps"] == 6
    res = json.loads((run / "eval_n2" / "results.json").read_text())
    assert res["agent"]["n_action_steps"] == 2
    assert (run / "policy" / "model.safetensors").read_bytes() == weights
    assert (
        "actions executed per predicted chunk: 2" in (tmp_path / "out" / "ablation.md").read_text()
    )
    with pytest.raises(ConfigError, match="n_action_steps=0"):
        ablation.ablate("chip_pick", variants=("vision_only",), n_action_steps=0, **kwargs)


def test_ablate_rolls_each_policy_out_on_its_own_training_episodes_beside_the_test_set(
    tmp_path, monkeypatch
):
    """`train_trials`: the over-fit check replays the scenarios of the run's own store's
    episodes (not a fresh plan), is reported per variant, and is not rolled out again."""
    from gelfusion import ablation
    from gelfusion.collect import store_scenarios
    from gelfusion.data.episodes import EpisodeStore

    kwargs = _tiny_study(tmp_path, seeds=2)
    rows = ablation.ablate("chip_pick", variants=("vision_only",), train_trials=2, **kwargs)
    own = rows[0]["own_episodes"]
    assert own["trials"] == 4 and len(own["success_rate_per_seed"]) == 2
    run = tmp_path / "work" / "vision_only" / "seed1"
    res = json.loads((run / "eval_own" / "results.json").read_text())
    (store,) = (tmp_path / "work").glob("*.zarr")
    assert res["scenarios"] == "train" and res["store"] == str(store.resolve())
    stored = store_scenarios(EpisodeStore(store))
    assert [t["seed"] for t in res["per_trial"]] == [s.seed for s in stored]
    report = (tmp_path / "out" / "ablation.md").read_text()
    assert "own training episodes" in report
    assert f"| {own['successes']}/4 |" in report
    monkeypatch.setattr(ablation, "evaluate", lambda *a, **k: pytest.fail("rolled out again"))
    assert ablation.ablate("chip_pick", variants=("vision_only",), train_trials=2, **kwargs) == rows
    without = ablation.ablate("chip_pick", variants=("vision_only",), **kwargs)
    assert without[0]["own_episodes"] is None
    assert "own training episodes" not in (tmp_path / "out" / "ablation.md").read_text()


def test_learning_curves_read_both_open_loop_errors_and_survive_a_cut_line(tmp_path):
    """read_curve: samples = step x batch, the TCP and the width error per validation (NaN for
    a log without the width), a line cut short by a kill skipped; the chart has both panels."""
    import math

    from gelfusion.ablation import plot_learning_curves, read_curve

    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text(
        '{"step": 10, "train/loss": 0.5}\n'
        '{"step": 20, "val/action_mm": 8.0}\n'
        '{"step": 40, "val/action_mm": 4.0, "val/gripper_mm": 0.5}\n'
        '{"step": 60, "val/act'
    )
    points = read_curve(run, batch_size=16)
    assert [p[:2] for p in points] == [(320, 8.0), (640, 4.0)]
    assert math.isnan(points[0][2]) and points[1][2] == 0.5
    assert read_curve(tmp_path / "missing", 16) == []
    plot_learning_curves({"gelfusion": [points]}, tmp_path / "curves.png", "chip_pick (small)")
    assert (tmp_path / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_ablate_all_runs_each_task_in_its_own_folders(tmp_path, monkeypatch, capsys):
    """`--task all`: the three tasks in turn, --work and --out as parents (WORK/TASK_SIZE,
    OUT/TASK), the other flags passed to each; each task's table is printed under its name."""
    from gelfusion import ablation

    calls = []

    def fake(task, size, variants, **kwargs):
        calls.append((task, size, kwargs["work_dir"], kwargs["out_dir"], kwargs["seeds"]))
        return [{"variant": "gelfusion", "successes": 1, "trials": 2, "failure_modes": {}}]

    monkeypatch.setattr(ablation, "ablate", fake)
    argv = ["ablate", "--task", "all", "--seeds", "3", "--work", tmp_path / "w", "--out", tmp_path]
    assert main([str(a) for a in argv]) == 0
    assert calls == [
        (t, "small", tmp_path / "w" / f"{t}_small", tmp_path / t, 3)
        for t in ("wipe", "insertion", "chip_pick")
    ]
    printed = capsys.readouterr().out
    assert all(f"{t}:\n" in printed for t in ("wipe", "insertion", "chip_pick"))
    calls.clear()
    assert main(["ablate", "--task", "wipe"]) == 0  # one task: the defaults as before
    assert calls == [("wipe", "small", None, None, 1)]


def test_ablate_collects_its_demonstrations_as_asked_into_a_store_named_for_it(tmp_path, capsys):
    """`--dart-noise` / `--dart-rate` (and insertion's `--contact-fraction`, `--rim-dwell`) reach
    the study's collection: the store is named for them (the default name is unchanged, so older
    studies resume), records them, and the report's header says how the data were collected."""
    from gelfusion import ablation
    from gelfusion.data.episodes import EpisodeStore

    assert ablation.store_name("insertion", 50, {}) == "insertion_50demos.zarr"
    assert ablation.store_name("insertion", 50, {"dart_noise": 0.0, "rim_dwell": 0}) == (
        "insertion_50demos.zarr"
    )
    assert (
        ablation.store_name("insertion", 500, {"dart_noise": 0.01, "contact_fraction": 1.0})
        == "insertion_500demos_dart10mm_contact100.zarr"
    )
    assert (
        ablation.store_name("insertion", 500, {"dart_noise": 0.01, "grasp_offset": 0.006})
        == "insertion_500demos_dart10mm_offset6mm.zarr"
    )
    said = ablation.describe_demonstrations(500, {"grasp_offset": 0.006})
    assert said == "500 (close up to 6 mm off the peg's centre)"
    over = {"dart_noise": 0.01, "dart_over_hole": True}
    assert (
        ablation.store_name("insertion", 200, over) == "insertion_200demos_dart10mm_overhole.zarr"
    )
    assert "over the hole" in ablation.describe_demonstrations(200, over)
    missed = {"hole_miss": 0.02}
    assert ablation.store_name("insertion", 200, missed) == "insertion_200demos_holemiss20mm.zarr"
    assert (
        ablation.describe_demonstrations(200, missed) == "200 (carry up to 20 mm beside the hole)"
    )
    assert ablation.store_name("insertion", 200, {"dart_over_hole": False}) == (
        "insertion_200demos.zarr"
    )
    argv = ["ablate", "--task", "chip_pick", "--variants", "vision_only", "--encoders", "preset"]
    argv += ["--demos", "2", "--trials", "1", "--steps", "2", "--dart-noise", "0.004"]
    argv += ["--dart-rate", "0.5", "--work", tmp_path / "work", "--out", tmp_path / "out"]
    argv += ["--no-progress", *TINY_TRAIN]
    assert main([str(a) for a in argv]) == 0
    store = tmp_path / "work" / "chip_pick_2demos_dart4mm_rate0.5.zarr"
    with EpisodeStore(store) as s:
        record = s.root.attrs["gelfusion_collect"]
        assert s.n_episodes == 2
    assert record["dart_noise"] == 0.004 and record["dart_rate"] == 0.5
    report = (tmp_path / "out" / "ablation.md").read_text()
    assert "demonstrations: 2 (DART noise bursts of 0.004 m (rate 0.5))" in report
    capsys.readouterr()
    # an option the task has not is refused in one line, before anything is collected
    argv[argv.index("--dart-noise")] = "--contact-fraction"
    assert main([str(a) for a in argv]) == 2
    assert "contact" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "work").glob("*.zarr")) == [store.name]
