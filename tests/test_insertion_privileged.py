"""`benchmarks/insertion_privileged.py`'s egocentric answer: the offsets a camera on the TCP would
see (zero over the peg, moving against a shift of the TCP), and a wrong `--answer` refused."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import torch

from gelfusion.models.label_head import LabelHead
from gelfusion.models.normalizer import symlog
from gelfusion.sim import get_task
from gelfusion.sim.tasks.insertion.scenarios import test_scenarios as insertion_test_scenarios
from gelfusion.sim.tasks.insertion.scene import BOX_TOP

_PATH = Path(__file__).parents[1] / "benchmarks" / "insertion_privileged.py"
_spec = importlib.util.spec_from_file_location("insertion_privileged", _PATH)
privileged = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(privileged)


def test_egocentric_answer_is_the_offset_seen_from_the_tcp():
    sc = insertion_test_scenarios()[4]
    world = torch.as_tensor(privileged.privileged(sc)).double()  # peg xy, hole xy in dm
    peg, hole = world[:2] / 10, world[2:] / 10
    over_peg = torch.tensor([[*peg.tolist(), BOX_TOP + 0.02]], dtype=torch.float64)  # (1, 3)
    answer = privileged.egocentric(world, over_peg)[0]
    assert answer.shape == (privileged.TCP_DIMS,)
    assert torch.allclose(answer[[0, 1, 4, 5]], torch.zeros(4), atol=1e-6)  # on the peg
    assert torch.allclose(answer[6:8], ((hole - peg) * 10).float(), atol=1e-6)  # hole, dm
    assert answer[8].item() == pytest.approx(0.2, abs=1e-6)  # 2 cm above the box top, in dm
    shifted = over_peg.clone()
    shifted[0, 0] += 0.01
    moved = privileged.egocentric(world, shifted)[0]
    assert moved[4].item() == pytest.approx(-0.1, abs=1e-6)  # the peg 1 cm behind, in dm
    # companded: -log1p(10 mm / 5 mm), finer near the peg than far from it
    assert moved[0].item() == pytest.approx(-torch.log1p(torch.tensor(2.0)).item(), abs=1e-5)


def test_the_estimate_is_the_label_heads_reading_laid_out_as_the_egocentric_answer():
    """`--answer estimate`: the label head's peg tip and hole (TCP frame) in the answer's slots,
    the height from the TCP's own position; the same features give the same estimate."""
    spec = get_task("insertion").labels()[1].vision
    head = LabelHead(8, 4, spec, symlog_scale=0.02).eval()
    torch.nn.init.zeros_(head.mlp[-1].weight)
    names = [n for n, _ in spec]
    want = {"peg_tip_x": 0.003, "peg_tip_y": -0.001, "hole_x": 0.04, "hole_y": -0.2}
    want |= {"hole_near_x": 0.002, "hole_near_y": 0.007}
    with torch.no_grad():  # a constant reading: bias = the companded labels (mean 0, std 1)
        for n, v in want.items():
            head.mlp[-1].bias[names.index(n)] = symlog(torch.tensor(v), 0.02)
    tcp = torch.tensor([[0.1, 0.2, BOX_TOP + 0.05]])
    feats = torch.randn(1, 8)
    est = privileged.estimated(head, feats, tcp, privileged.ESTIMATED["estimate"])[0]
    assert est.shape == (privileged.TCP_DIMS,)
    offsets = torch.tensor([0.003, -0.001, 0.04, -0.2])
    assert torch.allclose(est[4:8], offsets * 10, atol=1e-5)  # dm
    assert torch.allclose(est[:4], symlog(offsets, 0.005) / 0.005, atol=1e-4)
    assert est[8].item() == pytest.approx(0.5, abs=1e-5)  # 5 cm above the box top, in dm
    # `--answer estimate_near`: the near-hole labels' hole after the others, 13 numbers
    near = privileged.estimated(head, feats, tcp, privileged.ESTIMATED["estimate_near"])[0]
    assert near.shape == (13,)
    assert torch.allclose(near[6:12], torch.cat([offsets, torch.tensor([0.002, 0.007])]) * 10)
    assert torch.allclose(near[:4], est[:4]) and near[12] == est[8]


def test_unknown_answer_is_refused(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["insertion_privileged.py", "train", "--answer", "camera"])
    with pytest.raises(SystemExit, match="--answer 'camera': expected one of"):
        privileged.main()


def test_touch_shift_moves_the_read_in_hand_offset_and_nothing_else():
    """`copy --touch`: the pads' centroids move apart so that the offset read off them, mm per unit
    times (u_left - u_right) / 2, changes by the shift; area, height and the images stay."""
    from test_train import TINY

    from gelfusion.config import load_preset
    from gelfusion.models.policy import CONTACT, GelFusionPolicy
    from gelfusion.schema import GEL_LEFT, GEL_RIGHT
    from gelfusion.tactile import contact_geometry

    cfg = load_preset("gelfusion", "small", [*TINY, "policy.use_contact=true"]).policy
    policy = GelFusionPolicy(cfg)
    h, w = cfg.tactile_shape
    policy.fit_contact_background(torch.zeros(1, 3, h, w), torch.zeros(1, 3, h, w))
    obs = {}
    for key, col in ((GEL_LEFT, w // 4), (GEL_RIGHT, w // 2)):
        frames = torch.zeros(1, 2, 3, h, w)
        frames[..., h // 3 : h // 2, col : col + 3] = 1.0  # a press left of / at the pad's centre
        obs[key] = frames
    before = [contact_geometry(obs[k], torch.zeros(3, h, w)) for k in (GEL_LEFT, GEL_RIGHT)]
    privileged.shift_touch(policy, obs, mm=6.1, mm_per_unit=-12.2)
    after = [obs[k + CONTACT] for k in (GEL_LEFT, GEL_RIGHT)]
    read = [
        -12.2 * (g[..., 1] - f[..., 1]) / 2
        for g, f in ((before[0], before[1]), (after[0], after[1]))
    ]
    torch.testing.assert_close(read[1] - read[0], torch.full((1, 2), 6.1))
    for b, a in zip(before, after):
        torch.testing.assert_close(a[..., [0, 2]], b[..., [0, 2]])  # area and height unchanged
    assert torch.equal(obs[GEL_LEFT][..., h // 3, w // 4], torch.ones(1, 2, 3))  # images kept


def test_at_the_rim_reads_the_tip_and_the_tcp_where_the_held_tip_first_comes_down():
    import numpy as np

    hole = np.array([0.2, -0.1])

    def info(tip_xy, tip_z, held=True):
        return {
            "peg_tip": np.array([*tip_xy, tip_z]),
            "target_hole": hole,
            "held": held,
            "peg_axis": np.array([0.0, np.sin(0.05), np.cos(0.05)]),
        }

    infos = [
        info(hole + [0.003, 0.0], BOX_TOP + 0.001, held=False),  # not held: not yet
        info(hole + [0.05, 0.0], BOX_TOP + 0.001),  # held, but 5 cm off the hole
        info(hole + [0.003, -0.001], BOX_TOP + 0.010),  # over the hole, still high
        info(hole + [0.002, -0.001], BOX_TOP + 0.001),  # this one
        info(hole, BOX_TOP - 0.010),
    ]
    tcp_mm = np.zeros((len(infos), 4))
    tcp_mm[:, :2] = (hole + [-0.001, 0.0]) * 1000  # the TCP 1 mm short of the centre in x
    rim = privileged.at_the_rim(infos, tcp_mm)
    np.testing.assert_allclose(rim["tip"], [2.0, -1.0], atol=1e-9)
    np.testing.assert_allclose(rim["tcp"], [-1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(rim["in_hand"], [3.0, -1.0], atol=1e-9)
    assert rim["tilt"] == pytest.approx(np.degrees(0.05))
    assert privileged.at_the_rim(infos[:3], tcp_mm[:3]) is None
    # at that step the gripper leans 0.02 rad the peg's way (its reversed approach axis toward
    # +y): of the peg's 0.05 rad from the vertical, 0.02 are the gripper's, 0.03 the peg's in hand
    rotvecs = np.tile([np.pi, 0.0, 0.0], (len(infos), 1))
    rotvecs[3, 0] = np.pi - 0.02
    rim = privileged.at_the_rim(infos, tcp_mm, rotvecs)
    assert rim["gripper_tilt"] == pytest.approx(np.degrees(0.02), abs=1e-6)
    assert rim["in_hand_tilt"] == pytest.approx(np.degrees(0.03), abs=1e-6)
    upright = privileged.at_the_rim(infos, tcp_mm, np.tile([np.pi, 0.0, 0.0], (len(infos), 1)))
    assert upright["gripper_tilt"] == pytest.approx(0.0, abs=1e-6)
    assert upright["in_hand_tilt"] == pytest.approx(np.degrees(0.05), abs=1e-6)
    # upright, the pads run along world x (the fingers close along y): the tip 2 mm along, 1 across
    assert (upright["along"], upright["across"]) == pytest.approx((2.0, -1.0))
    # the gripper turned 90 degrees about the vertical: the pads now run along world y
    turned = np.tile([np.pi / np.sqrt(2), np.pi / np.sqrt(2), 0.0], (len(infos), 1))
    rim = privileged.at_the_rim(infos, tcp_mm, turned)
    assert (rim["along"], rim["across"]) == pytest.approx((-1.0, -2.0))
    table = privileged.by_pad_axis([(0.5, -2.5, True), (-1.5, 0.2, False), (4.0, 0.9, True)])
    assert table[1:] == [
        "0-1 mm | 1 / 1 | 1 / 2",
        "1-2 mm | 0 / 1 | 0 / 0",
        "2-3.5 mm | 0 / 0 | 1 / 1",
        "3.5-inf mm | 1 / 1 | 0 / 0",
    ]
