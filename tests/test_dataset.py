"""SequenceDataset: windows, padding, stride, actions, split, augmentation, determinism, loading."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, Subset

from gelfusion.data.dataset import SequenceDataset
from gelfusion.data.episodes import EpisodeStore
from gelfusion.data.synthetic import make_synthetic_store
from gelfusion.data.transforms import stack_observations
from gelfusion.errors import DatasetError
from gelfusion.geometry import pose10_to_matrix, pose_to_matrix, relative_transform
from gelfusion.schema import ACTION, CAMERA, EEF_POS, EEF_ROT, GEL_LEFT, GEL_RIGHT, GRIPPER

LENGTHS = (5, 8, 6)
PX = 12


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Tiny per-sample tensor ops are far slower with 2 threads on a contended 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def indexed_episode(start: int, n: int, episode: int, with_action: bool) -> dict:
    """Frame f (global index) is visible everywhere: pos x = f, image pixels = f, action[:,0] = f."""
    f = np.arange(start, start + n)
    ep = {
        EEF_POS: np.stack([f, np.full(n, episode), np.zeros(n)], -1).astype(np.float32),
        EEF_ROT: np.stack([0.1 * (f - start), 0.05 * f, np.zeros(n)], -1).astype(np.float32),
        GRIPPER: (0.01 * f[:, None]).astype(np.float32),
    }
    for key in (CAMERA, GEL_LEFT, GEL_RIGHT):
        ep[key] = np.broadcast_to(f[:, None, None, None], (n, PX, PX, 3)).astype(np.uint8)
    if with_action:
        ep[ACTION] = np.zeros((n, 10), np.float32)
        ep[ACTION][:, 0] = f
        ep[ACTION][:, 3], ep[ACTION][:, 7] = 1, 1  # identity rotation rows
    return ep


def make_indexed_store(path, with_action: bool = True) -> EpisodeStore:
    store = EpisodeStore.create(path)
    start = 0
    for e, n in enumerate(LENGTHS):
        store.append_episode(indexed_episode(start, n, e, with_action))
        start += n
    return store


@pytest.fixture(scope="module")
def indexed(tmp_path_factory):
    path = tmp_path_factory.mktemp("idx") / "idx.zarr"
    make_indexed_store(path).close()
    return path


@pytest.fixture(scope="module")
def derived(tmp_path_factory):
    path = tmp_path_factory.mktemp("der") / "der.zarr"
    make_indexed_store(path, with_action=False).close()
    return path


@pytest.fixture(scope="module")
def textured(tmp_path_factory):
    path = tmp_path_factory.mktemp("tex") / "tex.zarr"
    make_synthetic_store(path, 6, 10, camera_size=(24, 24), tactile_size=(16, 16)).close()
    return path


SIZES = {CAMERA: (PX, PX), GEL_LEFT: (PX, PX), GEL_RIGHT: (PX, PX)}


def dataset(path, **kw) -> SequenceDataset:
    kw = {"val_ratio": 0.0, "augment": False, **kw}
    return SequenceDataset(path, kw.pop("image_sizes", SIZES), **kw)


def frame_ids(sample, key) -> list[int]:
    """Frame index of each obs step, read back from its (constant-valued) pixels or pos x."""
    if key == EEF_POS:
        return sample["obs"][key][:, 0].round().int().tolist()
    return (sample["obs"][key][:, 0, 0, 0] * 255).round().int().tolist()


def test_one_sample_per_frame_of_the_chosen_episodes(indexed):
    assert len(dataset(indexed)) == sum(LENGTHS)


def test_obs_before_episode_start_repeat_its_first_frame(indexed):
    ds = dataset(indexed, n_obs_steps=3)
    # sample 5 is the first frame of episode 1 (global frame 5); sample 6 is its second
    assert frame_ids(ds[5], EEF_POS) == [5, 5, 5]
    assert frame_ids(ds[6], CAMERA) == [5, 5, 6]
    assert frame_ids(ds[9], GEL_LEFT) == [7, 8, 9]


def test_actions_after_episode_end_repeat_its_last_action(indexed):
    ds = dataset(indexed)
    last_of_episode_1 = 12
    assert ds[10]["action"][:, 0].int().tolist() == [10, 11, 12] + [last_of_episode_1] * 13


def test_obs_stride_downsamples_the_window_ending_now(indexed):
    ds = dataset(indexed, n_obs_steps=3, obs_stride=2)
    assert frame_ids(ds[12], EEF_POS) == [8, 10, 12]
    assert frame_ids(ds[8], CAMERA) == [5, 6, 8]  # 4 is before episode 1: padded with frame 5


def test_tactile_horizon_may_exceed_the_camera_horizon(indexed):
    ds = dataset(indexed, n_obs_steps=2, tactile_obs_steps=4)
    s = ds[9]
    assert s["obs"][GEL_RIGHT].shape == (4, 3, PX, PX)
    assert frame_ids(s, GEL_RIGHT) == [6, 7, 8, 9]
    assert frame_ids(s, CAMERA) == [8, 9] and frame_ids(s, EEF_POS) == [8, 9]


def test_only_requested_keys_are_returned(indexed):
    s = dataset(indexed, image_sizes={CAMERA: (PX, PX)})[0]
    assert set(s["obs"]) == {CAMERA, EEF_POS, EEF_ROT, GRIPPER}
    assert s["obs"][CAMERA].dtype == torch.float32 and s["action"].shape == (16, 10)


def test_missing_requested_key_is_a_dataset_error(tmp_path):
    store = make_indexed_store(tmp_path / "s.zarr")
    del store.root["data"][GEL_LEFT]
    with pytest.raises(DatasetError, match=r"s\.zarr: data/gel_left_rgb is missing"):
        dataset(tmp_path / "s.zarr")


def test_derived_actions_are_the_next_poses_in_10d(derived):
    ds = dataset(derived, image_sizes={})
    lowdim = ds.get_lowdim_batch()
    act = lowdim["action"][6]  # window at global frame 6 (episode 1: frames 5..12)
    assert act[:, 0].int().tolist() == list(range(7, 13)) + [12] * 10
    T, grip = pose10_to_matrix(act[0].double())
    expected = pose_to_matrix(ds.lowdim[EEF_POS][7].astype(np.float64), ds.lowdim[EEF_ROT][7])
    np.testing.assert_allclose(T.numpy(), expected, atol=1e-5)
    np.testing.assert_allclose(grip.item(), 0.07, atol=1e-6)


@pytest.mark.parametrize("offset", [0, 1])
def test_relative_to_last_observed_pose_puts_the_window_origin_at_identity(derived, offset):
    """The last obs frame is the action window's time origin: with UMI's convention (offset 0)
    action[0] maps to identity; with next-pose actions (offset 1) action[0] is pose t+1 seen
    from pose t, the same relative motion the obs frames show."""
    ds = dataset(derived, image_sizes={}, n_obs_steps=2, derived_action_offset=offset)
    b = ds.get_lowdim_batch()
    pos, rot = b["obs"][EEF_POS].double(), b["obs"][EEF_ROT].double()
    T_ref = pose_to_matrix(pos[:, -1], rot[:, -1])  # (N, 4, 4) last observed pose
    T_act, _ = pose10_to_matrix(b["action"].double())  # (N, 16, 4, 4)
    rel = relative_transform(T_act, T_ref[:, None])
    eye = torch.eye(4, dtype=torch.float64).expand_as(rel[:, 0])
    np.testing.assert_allclose(relative_transform(T_ref, T_ref).numpy(), eye.numpy(), atol=1e-6)
    if offset == 0:
        np.testing.assert_allclose(rel[:, 0].numpy(), eye.numpy(), atol=1e-5)
    else:
        cur = torch.from_numpy(ds.current)
        nxt = torch.minimum(cur + 1, torch.from_numpy(ds.last))
        P, R = (
            torch.from_numpy(ds.lowdim[EEF_POS]).double(),
            torch.from_numpy(ds.lowdim[EEF_ROT]).double(),
        )
        expected = relative_transform(
            pose_to_matrix(P[nxt], R[nxt]), pose_to_matrix(P[cur], R[cur])
        )
        np.testing.assert_allclose(rel[:, 0].numpy(), expected.numpy(), atol=1e-5)
        assert not torch.allclose(rel[:, 0], eye, atol=1e-3)


def test_lowdim_batch_matches_the_samples(indexed):
    ds = dataset(indexed, image_sizes={}, n_obs_steps=3, obs_stride=2)
    b = ds.get_lowdim_batch()
    assert b["action"].shape == (len(ds), 16, 10)
    for i in (0, 6, len(ds) - 1):
        s = ds[i]
        torch.testing.assert_close(b["action"][i], s["action"])
        for k in (EEF_POS, EEF_ROT, GRIPPER):
            torch.testing.assert_close(b["obs"][k][i], s["obs"][k])


def test_split_is_by_episode_disjoint_and_fixed_by_seed(textured):
    def split(seed, **kw):  # low-dim only: the split does not depend on images
        return SequenceDataset(textured, {}, val_ratio=0.34, seed=seed, **kw)

    train = split(3)
    val = train.get_validation_dataset()
    assert len(val.episodes) == 2 and len(train.episodes) == 4
    assert set(train.episodes).isdisjoint(val.episodes)
    assert split(3, split="val").episodes.tolist() == val.episodes.tolist()
    assert len({tuple(split(s).episodes) for s in range(6)}) > 1
    assert not val.augment and train.augment


def test_augmentation_is_off_in_eval_and_matches_the_deployment_stacking(textured):
    ds = SequenceDataset(
        textured, {CAMERA: (24, 24), GEL_LEFT: (16, 16)}, val_ratio=0.0, augment=False
    )
    a, b = ds[13], ds[13]
    torch.testing.assert_close(a["obs"][CAMERA], b["obs"][CAMERA])
    with EpisodeStore(textured) as store:
        ep = store.get_episode(1)  # sample 13 = frame 3 of episode 1
    history = [{k: v[t] for k, v in ep.items()} for t in range(4)]
    obs = stack_observations(history, {CAMERA: (24, 24), GEL_LEFT: (16, 16)}, [EEF_POS, GRIPPER])
    torch.testing.assert_close(obs[CAMERA][0], a["obs"][CAMERA])
    torch.testing.assert_close(obs[GEL_LEFT][0], a["obs"][GEL_LEFT])
    torch.testing.assert_close(obs[EEF_POS][0], a["obs"][EEF_POS])


def test_training_augments_the_wrist_camera_but_never_colour_jitters_tactile(tmp_path):
    store = make_indexed_store(tmp_path / "s.zarr")  # constant-colour frames
    store.close()
    ds = dataset(tmp_path / "s.zarr", augment=True)
    torch.manual_seed(0)
    samples = [ds[9] for _ in range(8)]
    cams = torch.stack([s["obs"][CAMERA] for s in samples])
    assert (cams - cams[0]).abs().max() > 0.01  # jitter differs between draws
    for s in samples:  # a crop of a constant image is the same constant: no jitter on the gel
        assert frame_ids(s, GEL_LEFT) == [8, 9]
        assert s["obs"][GEL_LEFT].std(dim=(1, 2, 3)).max() < 1e-6


def test_both_frames_of_a_tactile_window_get_the_same_crop(textured, tmp_path):
    from gelfusion.data.synthetic import synthetic_episode

    store = EpisodeStore.create(tmp_path / "static.zarr")
    ep = synthetic_episode(6, np.random.default_rng(2), (16, 16), (16, 16))
    ep[GEL_LEFT][:] = ep[GEL_LEFT][0]  # a static gel: its frames are identical
    store.append_episode(ep)
    ds = SequenceDataset(tmp_path / "static.zarr", {GEL_LEFT: (16, 16)}, val_ratio=0.0)
    torch.manual_seed(1)
    crops = [ds[4]["obs"][GEL_LEFT] for _ in range(6)]
    for x in crops:
        torch.testing.assert_close(x[0], x[1])
    assert any((x - crops[0]).abs().max() > 0.01 for x in crops[1:])  # the crop itself is random


def test_loader_with_two_workers_is_deterministic_given_the_seed(textured):
    ds = SequenceDataset(textured, {CAMERA: (24, 24), GEL_LEFT: (16, 16)}, val_ratio=0.0)

    def first_batches(seed):
        g = torch.Generator().manual_seed(seed)
        loader = DataLoader(ds, batch_size=8, shuffle=True, num_workers=2, generator=g)
        return [b for b, _ in zip(loader, range(3))]

    a, b, c = first_batches(7), first_batches(7), first_batches(8)
    for x, y in zip(a, b):
        torch.testing.assert_close(x["obs"][CAMERA], y["obs"][CAMERA])
        torch.testing.assert_close(x["action"], y["action"])
    assert not torch.allclose(a[0]["obs"][CAMERA], c[0]["obs"][CAMERA])
    assert a[0]["obs"][CAMERA].shape == (8, 2, 3, 24, 24)


def test_uncached_store_reads_per_sample_the_same_frames(textured):
    kw = {"val_ratio": 0.0, "augment": False}
    cached = SequenceDataset(textured, {CAMERA: (20, 20)}, **kw)
    direct = SequenceDataset(textured, {CAMERA: (20, 20)}, cache_bytes=0, **kw)
    assert cached._frame_source == "cache" and direct._frame_source == "store"
    for i in (0, 17, 59):
        torch.testing.assert_close(cached[i]["obs"][CAMERA], direct[i]["obs"][CAMERA])
    # forked workers open their own store handle (zarr resets its IO thread after fork)
    loader = DataLoader(Subset(direct, range(24)), batch_size=12, num_workers=2)
    batches = list(loader)
    torch.testing.assert_close(batches[1]["obs"][CAMERA][5], cached[17]["obs"][CAMERA])


def test_colour_jitter_with_zero_spread_is_identity_and_keeps_grey_grey():
    from gelfusion.data.transforms import ColorJitter

    x = torch.rand(2, 3, 8, 8)
    torch.testing.assert_close(ColorJitter(0, 0, 0, 0)(x), x)
    torch.manual_seed(0)
    grey = torch.full((2, 3, 4, 4), 0.4)
    y = ColorJitter(0.3, 0.4, 0.5, 0.08)(grey)
    torch.testing.assert_close(y, y[:, :1].expand_as(y))  # brightness/contrast only on grey


def test_colour_jitter_gives_every_frame_of_a_window_the_same_map():
    from gelfusion.data.transforms import ColorJitter

    torch.manual_seed(3)
    frame = torch.rand(1, 3, 8, 8)
    y = ColorJitter(0.3, 0.4, 0.5, 0.08)(frame.expand(2, 3, 8, 8).clone())
    torch.testing.assert_close(y[0], y[1])
    assert (y[0] - frame[0]).abs().max() > 1e-3


def test_a_store_smaller_than_the_policy_reads_is_named_in_a_warning(indexed, caplog):
    """Training upsamples frames stored below the policy's shape while evaluation renders that
    shape, so the store and the command that records it at the right size are named."""
    with caplog.at_level("WARNING", logger="gelfusion.data.dataset"):
        dataset(indexed)
        assert not caplog.records
        dataset(indexed, image_sizes={**SIZES, CAMERA: (PX + 4, PX + 4)})
    (record,) = caplog.records
    assert f"{CAMERA} frames are {PX}x{PX} px" in record.getMessage()
    assert f"--camera-size {PX + 4} {PX + 4}" in record.getMessage()
