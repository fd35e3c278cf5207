"""`gelfusion collect` / `gelfusion render`: stores of successful demos, resuming, atomicity, video."""

from __future__ import annotations

import numpy as np
import pytest

from gelfusion import collect as collect_lib
from gelfusion import schema
from gelfusion.cli import main
from gelfusion.data.episodes import EpisodeStore
from gelfusion.errors import ConfigError, DatasetError
from gelfusion.sim import make_env
from gelfusion.sim.perturbation import Perturbation
from gelfusion.sim.tasks import insertion, wipe


def test_collect_stores_successful_expert_episodes_in_the_schema(tmp_path):
    out = tmp_path / "wipe.zarr"
    summary = collect_lib.collect("wipe", out, episodes=2, seed=0, progress=False)
    assert summary["episodes"] == 2 and summary["kept"].total() == 2
    store = EpisodeStore(out)
    keys = {schema.CAMERA, schema.GEL_LEFT, schema.GEL_RIGHT, schema.EEF_POS, schema.EEF_ROT}
    assert keys | {schema.GRIPPER, schema.ACTION, schema.TIMESTAMP} <= set(store.keys)
    ep = store.get_episode(0)
    assert ep[schema.CAMERA].shape[1:] == (96, 96, 3) and ep[schema.GEL_LEFT].shape[1:] == (
        64,
        64,
        3,
    )
    assert ep[schema.ACTION].shape[1:] == (10,)
    np.testing.assert_allclose(np.diff(ep[schema.TIMESTAMP]), 0.1)
    meta = store.episode_meta(1)
    assert meta["task"] == "wipe" and meta["success"] and meta["source"] == "sim-expert"
    assert meta["seed"] == wipe.train_scenarios(2, seed=0)[1].seed


def test_rerunning_appends_only_the_missing_episodes(tmp_path):
    out = tmp_path / "wipe.zarr"
    collect_lib.collect("wipe", out, episodes=1, seed=0, progress=False)
    first = EpisodeStore(out).get_episode(0)[schema.ACTION]
    again = collect_lib.collect("wipe", out, episodes=1, seed=0, progress=False)
    assert again["new"] == 0 and again["episodes"] == 1
    more = collect_lib.collect("wipe", out, episodes=2, seed=0, progress=False)
    assert more["new"] == 1 and more["episodes"] == 2
    np.testing.assert_array_equal(EpisodeStore(out).get_episode(0)[schema.ACTION], first)


def test_an_interrupted_collection_keeps_whole_episodes_and_resumes(tmp_path, monkeypatch):
    out = tmp_path / "wipe.zarr"
    real = collect_lib.run_slot

    def interrupted(env, module, planned, i, seed, *dart):
        if i == 1:
            raise KeyboardInterrupt
        return real(env, module, planned, i, seed, *dart)

    monkeypatch.setattr(collect_lib, "run_slot", interrupted)
    with pytest.raises(KeyboardInterrupt):
        collect_lib.collect("wipe", out, episodes=2, seed=0, progress=False)
    store = EpisodeStore(out)  # validates: lengths agree with episode_ends
    assert store.n_episodes == 1
    monkeypatch.setattr(collect_lib, "run_slot", real)
    assert collect_lib.collect("wipe", out, episodes=2, seed=0, progress=False)["episodes"] == 2


def test_failed_demonstrations_are_discarded_and_replaced_by_the_same_kind(tmp_path, monkeypatch):
    real = collect_lib.record_episode
    calls = []

    def first_fails(env, expert, scenario, *perturb):
        episode, info = real(env, expert, scenario, *perturb)
        calls.append(scenario)
        if len(calls) == 1:
            info = {**info, "success": False, "failure_mode": "floating"}
        return episode, info

    monkeypatch.setattr(collect_lib, "record_episode", first_fails)
    summary = collect_lib.collect("wipe", tmp_path / "w.zarr", episodes=1, seed=0, progress=False)
    assert summary["episodes"] == 1 and summary["attempts"] == 2
    assert summary["modes"] == {"floating": 1}
    assert calls[0] != calls[1]
    assert collect_lib.scenario_key(calls[0]) == collect_lib.scenario_key(calls[1])


def test_store_scenarios_reads_back_each_episodes_scenario_replacements_included(
    tmp_path, monkeypatch
):
    real = collect_lib.record_episode
    used = []

    def first_fails(env, expert, scenario, *perturb):
        episode, info = real(env, expert, scenario, *perturb)
        if not used:
            info = {**info, "success": False, "failure_mode": "floating"}
        used.append(scenario)
        return episode, info

    monkeypatch.setattr(collect_lib, "record_episode", first_fails)
    out = tmp_path / "w.zarr"
    collect_lib.collect("wipe", out, episodes=2, seed=0, progress=False)
    planned = wipe.train_scenarios(2, seed=0)
    # slot 0 is a replacement of its planned scenario, slot 1 the plan's own
    assert collect_lib.store_scenarios(EpisodeStore(out)) == [used[1], planned[1]]
    assert used[1] != planned[0]


def test_store_scenarios_of_a_store_collect_did_not_write_is_one_line(tmp_path):
    out = tmp_path / "w.zarr"
    collect_lib.collect("wipe", out, episodes=1, seed=0, progress=False)
    store = EpisodeStore(out, mode="a")
    with pytest.raises(
        DatasetError, match=r"w\.zarr: a store of task 'wipe', expected 'insertion'"
    ):
        collect_lib.store_scenarios(store, task="insertion")
    assert len(collect_lib.store_scenarios(store, task="wipe")) == 1
    del store.root.attrs["gelfusion_collect"]
    with pytest.raises(DatasetError, match="not written by `gelfusion collect`"):
        collect_lib.store_scenarios(store)


def test_resuming_with_another_seed_is_refused(tmp_path):
    out = tmp_path / "wipe.zarr"
    collect_lib.collect("wipe", out, episodes=1, seed=0, progress=False)
    with pytest.raises(DatasetError, match="seed"):
        collect_lib.collect("wipe", out, episodes=1, seed=1, progress=False)


def test_cli_prints_expert_success_and_the_table(tmp_path, capsys):
    rc = main(
        [
            "collect",
            "--task",
            "wipe",
            "--episodes",
            "1",
            "--out",
            str(tmp_path / "w.zarr"),
            "--no-progress",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0
    assert "expert success: 1/1" in out and "paper table" in out


def test_render_writes_an_mp4_of_an_expert_episode(tmp_path):
    import av

    path = tmp_path / "wipe.mp4"
    assert (
        main(
            ["render", "--task", "wipe", "--test-index", "0", "--out", str(path), "--height", "96"]
        )
        == 0
    )
    with av.open(str(path)) as container:
        frames = [f for f in container.decode(video=0)]
    assert len(frames) > 100
    assert frames[0].width > 3 * 96  # wrist, two gels and the info strip side by side


def test_a_finished_collection_releases_the_store(tmp_path):
    """collect() drops its writer lock on return, and a full store is only read: a second
    process of a study (or this one) can open it again while the first keeps running."""
    out = tmp_path / "s.zarr"
    collect_lib.collect("chip_pick", out, 1, seed=0, progress=False)
    writer = EpisodeStore(out, mode="a")  # would raise "another writer" if the lock were held
    try:
        again = collect_lib.collect("chip_pick", out, 1, seed=0, progress=False)  # full: reads
        assert again["new"] == 0 and again["episodes"] == 1
    finally:
        writer.close()


def test_dart_noise_moves_the_arm_and_the_store_keeps_the_experts_actions(tmp_path):
    clean, noisy = tmp_path / "clean.zarr", tmp_path / "noisy.zarr"
    collect_lib.collect("insertion", clean, episodes=1, seed=0, progress=False)
    collect_lib.collect(
        "insertion", noisy, episodes=1, seed=0, progress=False, dart_noise=0.01, dart_rate=0.3
    )
    a, b = EpisodeStore(clean).get_episode(0), EpisodeStore(noisy).get_episode(0)
    # The approach is planned in the world, whatever the arm does: its actions are the same ...
    expert = insertion.Expert()
    env = collect_lib.make_env("insertion")
    obs, info = env.reset(options={"scenario": insertion.train_scenarios(1, seed=0)[0]})
    expert.reset(env)
    n = 0
    while expert.phase == "approach":
        expert.act(obs, info)
        n += 1
    env.close()
    assert n >= 3
    np.testing.assert_array_equal(a[schema.ACTION][:n], b[schema.ACTION][:n])
    # ... while the executed commands were offset, so the arm went elsewhere and came back
    drift = np.linalg.norm(a[schema.EEF_POS][1 : n + 1] - b[schema.EEF_POS][1 : n + 1], axis=1)
    assert drift.max() > 0.003
    record = EpisodeStore(noisy).root.attrs["gelfusion_collect"]
    assert record["dart_noise"] == 0.01 and record["dart_rate"] == 0.3
    with pytest.raises(DatasetError, match="dart_noise"):
        collect_lib.collect("insertion", noisy, episodes=2, seed=0, progress=False)
    with pytest.raises(DatasetError, match="dart_noise"):
        collect_lib.collect("insertion", clean, episodes=2, seed=0, progress=False, dart_noise=0.01)


def test_insertion_noise_stops_while_the_arm_settles_before_the_close():
    # The close waits for the arm to settle at the grasp height: a burst there would make when it
    # comes depend on the noise, which a policy cannot see.
    env = make_env("insertion")
    expert = insertion.Expert()
    noise = Perturbation(np.random.default_rng(0), 0.01, 0.0, 1.0)  # a burst wherever allowed
    seen = []

    def perturb(action, active, planar):
        out = noise(action, active=active, planar=planar)
        seen.append((expert.phase, bool(np.any(out[:3] != action[:3]))))
        return out

    collect_lib.record_episode(env, expert, insertion.train_scenarios(1, seed=0)[0], perturb)
    env.close()
    phases = [p for p, _ in seen]
    settle = [shifted for p, shifted in seen if p == "settle"]
    assert len(settle) >= 3 and not any(settle)
    assert any(shifted for p, shifted in seen if p == "descend")
    assert phases[phases.index("settle") + len(settle)] == "close"  # it leads into the close


@pytest.mark.parametrize("over_hole", [False, True])
def test_bursts_over_the_hole_are_sideways_and_only_with_the_option(over_hole):
    """`dart_over_hole`: bursts while the carried peg comes down over the hole ("lower",
    "align") move the executed TCP sideways, never down onto the box, and stop for the
    insertion; without it nothing is shifted over the hole."""
    env = make_env("insertion")
    expert = insertion.Expert(grasp_offset=0.006, dart_over_hole=over_hole)
    noise = Perturbation(np.random.default_rng(1), 0.01, 0.0, 1.0)  # a burst wherever allowed
    seen = []

    def perturb(action, active, planar):
        out = noise(action, active=active, planar=planar)
        seen.append((expert.phase, out[:2] != action[:2], out[2] != action[2]))
        return out

    collect_lib.record_episode(env, expert, insertion.train_scenarios(1, seed=0)[0], perturb)
    env.close()
    over = [(xy.any(), z) for p, xy, z in seen if p in insertion.Expert.OVER_HOLE_PHASES]
    assert len(over) >= 5 and not any(z for _, z in over)
    assert any(xy for xy, _ in over) == over_hole
    assert not any(xy.any() or z for p, xy, z in seen if p == "insert")
    assert any(z for p, _, z in seen if p == "transport")  # in free space, bursts go down too
    with pytest.raises(ValueError, match="dart_over_hole"):
        insertion.Expert(dart_over_hole=1)


def test_dart_over_hole_is_recorded_and_refused_where_it_cannot_act(tmp_path, capsys):
    out = tmp_path / "h.zarr"
    argv = ["collect", "--out", str(out), "--no-progress", "--dart-over-hole"]
    assert main([*argv, "--task", "insertion"]) == 2  # no bursts to extend
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--dart-noise" in err and not out.exists()
    assert main([*argv, "--task", "wipe", "--dart-noise", "0.01"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "hole" in err and not out.exists()
    ins = [*argv, "--task", "insertion", "--episodes", "1", "--dart-noise", "0.01"]
    assert main(ins) == 0
    assert EpisodeStore(out).root.attrs["gelfusion_collect"]["dart_over_hole"] is True
    with pytest.raises(DatasetError, match="dart_over_hole"):  # resumed without it
        collect_lib.collect("insertion", out, episodes=2, progress=False, dart_noise=0.01)


def test_a_missed_descent_lands_beside_the_peg_and_slides_onto_it_before_the_close():
    """`grasp_miss`: the descent ends beside the peg; there, with the arm settled, the expert
    slides onto the grasp point without noise (`centre` is not a free-space phase), settles
    again and closes on the peg; the episode still succeeds and its store records the option."""
    env = make_env("insertion")
    expert = insertion.Expert(grasp_miss=0.008)
    sc = insertion.train_scenarios(1, seed=0)[0]
    tcp_at, seen = {}, []

    def watch(action, active, planar):
        seen.append((expert.phase, active))
        tcp_at.setdefault(expert.phase, env.unwrapped.tcp_pose()[0].copy())
        return action

    episode, info = collect_lib.record_episode(env, expert, sc, watch)
    env.close()
    assert info["success"]
    order = [p for p, _ in seen]
    first_centre = order.index("centre")
    assert "settle" in order[:first_centre] and order[first_centre:].index("close") > 0
    assert all(not active for p, active in seen if p == "centre")
    miss = np.linalg.norm(expert.descent_xy - expert.grasp_xy)
    assert 0 < miss <= 0.008
    # when the slide starts the arm is at the grasp height, beside the peg by the miss
    beside = tcp_at["centre"]
    assert np.linalg.norm(beside[:2] - expert.descent_xy) < 0.003
    assert beside[2] == pytest.approx(episode[schema.EEF_POS][order.index("close"), 2], abs=0.003)
    assert np.linalg.norm(episode[schema.ACTION][order.index("close"), :2] - expert.grasp_xy) < 1e-6
    with pytest.raises(ValueError, match="grasp_miss"):
        insertion.Expert(grasp_miss=0.05)


def test_an_offset_close_carries_the_peg_off_the_tcp_and_still_inserts():
    """`grasp_offset`: the expert closes beside the peg's centre; the fingers centre it across
    the pads (y) but not along them (x), so the carried tip sits off the TCP by the offset's x,
    and the hand-eye offset measured once lifted still brings it into the hole. The clean expert
    (0) closes on the peg, and the draw comes after `grasp_miss`'s, whose descents are unchanged."""
    env = make_env("insertion")
    scs = insertion.train_scenarios(3, seed=0)
    rows = []
    for sc in scs:
        expert = insertion.Expert(grasp_offset=0.006)
        _, info = collect_lib.record_episode(env, expert, sc)
        offset = expert.grasp_xy - np.asarray(sc.peg_xy)
        rows.append((info["success"], offset, expert.tip_in_hand[:2]))
    clean = insertion.Expert()
    collect_lib.record_episode(env, clean, scs[0])
    missed = [insertion.Expert(grasp_miss=0.008, grasp_offset=g) for g in (0.0, 0.006)]
    for e in missed:
        env.reset(seed=scs[0].seed, options={"scenario": scs[0]})
        e.reset(env)
    env.close()
    assert all(ok for ok, _, _ in rows)
    offsets = np.array([o for _, o, _ in rows])
    in_hand = np.array([h for _, _, h in rows])
    assert np.linalg.norm(offsets, axis=1).max() <= 0.006 + 0.002  # the visual 0.5 mm noise
    assert np.abs(offsets[:, 0]).max() > 0.002  # the draws do move the close along the pads
    # along the pads the peg stays where the close put it (the tip hangs opposite the TCP's
    # shift); across them the fingers centre it
    np.testing.assert_allclose(in_hand[:, 0], -offsets[:, 0], atol=0.0012)
    assert np.abs(in_hand[:, 1]).max() < 0.0012
    assert np.linalg.norm(clean.tip_in_hand[:2]) < 0.0012
    np.testing.assert_allclose(
        missed[0].descent_xy - missed[0].grasp_xy, missed[1].descent_xy - missed[1].grasp_xy
    )
    with pytest.raises(ValueError, match="grasp_offset"):
        insertion.Expert(grasp_offset=0.01)


def test_a_missed_carry_lowers_the_peg_beside_the_hole_and_slides_it_over():
    """`hole_miss`: the carry and the lowering end beside the hole by up to the miss; 12 mm above
    the box the expert slides the tip over its estimate ("shift", at most 3 mm per step), lowers
    and inserts. The clean expert aims the carry at its estimate and never shifts."""
    env = make_env("insertion")
    sc = insertion.train_scenarios(2, seed=0)[1]
    seen = []

    def play(expert):
        def watch(action, active, planar):
            seen.append((expert.phase, action[:3].copy()))  # the phase after this action
            return action

        seen.clear()
        _, info = collect_lib.record_episode(env, expert, sc, watch)
        return info["success"], [p for p, _ in seen], np.array([a for _, a in seen])

    missed = insertion.Expert(hole_miss=0.03)
    ok, order, targets = play(missed)
    clean = insertion.Expert()
    clean_ok, clean_order, _ = play(clean)
    env.close()
    assert ok and clean_ok
    miss = float(np.linalg.norm(missed.carry_aim - missed.hole_estimate))
    assert 0.001 < miss <= 0.03
    first, last = order.index("shift"), order.index("align")
    assert order[first - 1] == "lower" and set(order[first:last]) == {"shift"}
    tip = lambda k: targets[k, :2] + missed.tip_in_hand[:2]  # noqa: E731  the commanded tip
    np.testing.assert_allclose(tip(first), missed.carry_aim, atol=1e-6)  # lowered beside it
    np.testing.assert_allclose(tip(last), missed.hole_estimate, atol=1e-6)  # then over it
    assert targets[first, 2] == pytest.approx(targets[last, 2])  # at one height
    steps = np.linalg.norm(np.diff(targets[first : last + 1], axis=0), axis=1)
    assert steps.max() <= 0.003 + 1e-6 and last - first >= miss / 0.003 - 1  # float32 actions
    assert "shift" not in clean_order
    np.testing.assert_array_equal(clean.carry_aim, clean.hole_estimate)
    with pytest.raises(ValueError, match="hole_miss"):
        insertion.Expert(hole_miss=0.05)


@pytest.mark.parametrize(
    ("flag", "other_task", "too_far", "value"),
    [
        ("--grasp-miss", "wipe", "0.02", 0.006),
        ("--grasp-offset", "chip_pick", "0.01", 0.004),
        ("--hole-miss", "wipe", "0.05", 0.02),
    ],
)
def test_grasp_options_are_recorded_and_refused_off_insertion(
    tmp_path, capsys, flag, other_task, too_far, value
):
    """`--grasp-miss` / `--grasp-offset`: refused in one line on a task without a peg and beyond
    their bound, leaving no store; recorded in the store's collect attributes."""
    out = tmp_path / "w.zarr"
    argv = ["collect", "--task", other_task, "--out", str(out), "--no-progress"]
    assert main([*argv, flag, "0.003"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and flag in err and not out.exists()
    ins = ["collect", "--task", "insertion", "--out", str(out), "--no-progress"]
    assert main([*ins, flag, too_far]) == 2
    assert too_far in capsys.readouterr().err and not out.exists()
    assert main([*ins, "--episodes", "1", flag, str(value)]) == 0
    key = flag[2:].replace("-", "_")
    assert EpisodeStore(out).root.attrs["gelfusion_collect"][key] == value


def test_a_gated_perturbation_passes_steps_clean_and_ends_its_burst():
    action = np.array([0.1, 0.2, 0.3, 1, 0, 0, 0, 1, 0, 0.02], np.float32)
    p = Perturbation(np.random.default_rng(0), 0.01, 0.0, 1.0)
    assert not np.array_equal(p(action), action)  # a burst started
    assert np.array_equal(p(action, active=False), action)
    assert p.left == 0
    shifted = p(action)  # a new burst, with a new offset
    assert np.all(shifted[3:] == action[3:])
    planar = p(action, planar=True)  # the same burst, its height as planned
    assert np.array_equal(planar[:2], shifted[:2]) and planar[2] == action[2]


@pytest.mark.parametrize("flag, value", [("--dart-noise", "0.5"), ("--dart-rate", "0")])
def test_bad_dart_settings_are_one_line_and_write_nothing(tmp_path, capsys, flag, value):
    out = tmp_path / "w.zarr"
    argv = ["collect", "--task", "wipe", "--out", str(out), "--no-progress", flag, value]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and flag in err and value in err
    assert not out.exists()


def test_a_store_collected_before_the_noise_fields_resumes_as_noiseless(tmp_path):
    out = tmp_path / "wipe.zarr"
    collect_lib.collect("wipe", out, episodes=1, seed=0, progress=False)
    store = EpisodeStore(out, mode="a")
    record = dict(store.root.attrs["gelfusion_collect"])
    del record["dart_noise"], record["dart_rate"]
    store.root.attrs["gelfusion_collect"] = record
    store.close()
    assert collect_lib.collect("wipe", out, episodes=2, seed=0, progress=False)["new"] == 1
    with pytest.raises(DatasetError, match="dart_noise"):
        collect_lib.collect("wipe", out, episodes=3, seed=0, progress=False, dart_noise=0.01)


def test_contact_fraction_sets_the_share_of_contact_corrected_insertion_scenarios():
    paper = insertion.train_scenarios(30, seed=3)
    assert sum(s.contact_corrected for s in paper) == 10  # the paper's third
    assert paper == insertion.train_scenarios(30, seed=3, contact_fraction=1 / 3)
    every = insertion.train_scenarios(30, seed=3, contact_fraction=1.0)
    assert all(s.contact_corrected for s in every)
    # a contact-corrected scenario's coarse alignment lands 2.5-5 mm off, a visual one < 1 mm
    assert min(np.hypot(*s.align_error) for s in every) >= 0.0025
    assert not any(s.contact_corrected for s in insertion.train_scenarios(30, 3, 0.0))


def test_collect_records_the_contact_fraction_and_refuses_it_where_it_means_nothing(tmp_path):
    out = tmp_path / "contact.zarr"
    collect_lib.collect("insertion", out, episodes=1, seed=0, progress=False, contact_fraction=1.0)
    store = EpisodeStore(out)
    assert store.root.attrs["gelfusion_collect"]["contact_fraction"] == 1.0
    assert int(store.episode_meta(0)["seed"]) == insertion.train_scenarios(1, 0, 1.0)[0].seed
    store.close()
    with pytest.raises(DatasetError, match="contact_fraction"):  # resumed with the paper's mix
        collect_lib.collect("insertion", out, episodes=2, seed=0, progress=False)
    with pytest.raises(ConfigError, match="insertion option"):
        collect_lib.collect("wipe", tmp_path / "w.zarr", 1, progress=False, contact_fraction=0.5)
    with pytest.raises(ConfigError, match=r"\[0, 1\]"):
        collect_lib.collect("insertion", tmp_path / "i.zarr", 1, progress=False, contact_fraction=2)
    assert not (tmp_path / "w.zarr").exists() and not (tmp_path / "i.zarr").exists()


def test_collect_records_the_rim_dwell_and_refuses_it_where_it_means_nothing(tmp_path, capsys):
    out = tmp_path / "dwell.zarr"
    argv = ["collect", "--task", "insertion", "--episodes", "1", "--out", str(out)]
    assert main([*argv, "--contact-fraction", "1", "--rim-dwell", "3", "--no-progress"]) == 0
    store = EpisodeStore(out)
    assert store.root.attrs["gelfusion_collect"]["rim_dwell"] == 3
    dwelt = store.get_episode(0)[schema.ACTION]
    store.close()
    # the option reaches the expert: the stored actions are those of Expert(rim_dwell=3)
    sc = insertion.train_scenarios(1, 0, 1.0)[0]
    env = make_env("insertion")
    try:
        direct, _ = collect_lib.record_episode(env, insertion.Expert(seed=0, rim_dwell=3), sc)
    finally:
        env.close()
    np.testing.assert_array_equal(dwelt, direct[schema.ACTION])
    at_once = tmp_path / "at_once.zarr"
    collect_lib.collect("insertion", at_once, 1, progress=False, contact_fraction=1.0)
    assert len(EpisodeStore(at_once).get_episode(0)[schema.ACTION]) != len(dwelt)
    with pytest.raises(DatasetError, match="rim_dwell"):  # resumed with the default expert
        collect_lib.collect("insertion", out, 2, progress=False, contact_fraction=1.0)
    with pytest.raises(ConfigError, match="insertion option"):
        collect_lib.collect("wipe", tmp_path / "w.zarr", 1, progress=False, rim_dwell=2)
    for bad in (-1, 2.5, True):
        with pytest.raises(ConfigError, match="--rim-dwell"):
            collect_lib.collect("insertion", tmp_path / "i.zarr", 1, progress=False, rim_dwell=bad)
    capsys.readouterr()
    assert (
        main(["collect", "--task", "wipe", "--out", str(tmp_path / "c.zarr"), "--rim-dwell", "4"])
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--rim-dwell" in err
    assert not any((tmp_path / n).exists() for n in ("w.zarr", "i.zarr", "c.zarr"))


def test_a_camera_size_renders_the_wrist_at_it_and_is_recorded(tmp_path, capsys):
    """`--camera-size` renders the wrist camera (not a resize of the size's frames): the store
    holds frames of that shape, records it, and a resume at another size is refused."""
    out = tmp_path / "w.zarr"
    collect_lib.collect("wipe", out, episodes=1, seed=0, progress=False, camera_size=(40, 56))
    store = EpisodeStore(out)
    ep = store.get_episode(0)
    assert ep[schema.CAMERA].shape[1:] == (40, 56, 3) and ep[schema.GEL_LEFT].shape[1:3] == (64, 64)
    assert store.root.attrs["gelfusion_collect"]["camera_size"] == [40, 56]
    store.close()
    with pytest.raises(DatasetError, match="camera_size"):
        collect_lib.collect("wipe", out, episodes=2, seed=0, progress=False)
    argv = ["collect", "--task", "wipe", "--out", str(tmp_path / "b.zarr"), "--no-progress"]
    assert main([*argv, "--camera-size", "4", "96"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--camera-size=4 96" in err
    assert not (tmp_path / "b.zarr").exists()
