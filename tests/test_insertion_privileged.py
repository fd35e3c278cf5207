"""`benchmarks/insertion_privileged.py`'s egocentric answer: the offsets a camera on the TCP would
see (zero over the peg, moving against a shift of the TCP), and a wrong `--answer` refused."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import torch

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


def test_unknown_answer_is_refused(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["insertion_privileged.py", "train", "--answer", "camera"])
    with pytest.raises(SystemExit, match="--answer 'camera': expected 'world' or 'tcp'"):
        privileged.main()
