"""DART-style noise on a scripted expert's executed actions (Laskey et al., 2017).

The expert keeps its own plan and never sees the offset, so the arm leaves the demonstration's
path and the expert's closed loop brings it back. Recorded with the expert's clean actions as
labels, such episodes teach a policy to correct from the states it drifts into; recorded with
privileged labels they cover the neighbourhood of the demonstrations (`gelfusion.pretrain`).
"""

from __future__ import annotations

import numpy as np

BURST_RATE = (
    0.15  # per clean step: the chance a noise burst starts (demonstrations and pretraining)
)


class Perturbation:
    """Noise on the executed actions, in bursts: from a clean step, with probability `rate` a
    burst of 2-6 steps starts that shifts the commanded TCP position and width by one Gaussian
    offset (std `noise`, `width_noise` m). Between bursts the expert's own settling checks pass
    (i.i.d. noise on every step of a few mm stalls the scripted experts in their
    wait-until-settled phases). `__call__(action, active=False)` passes a step through clean and
    ends a running burst: the gate for phases where an offset would wreck the episode;
    `planar=True` executes the step with the burst's sideways offset only (its height as planned):
    for phases near a surface that a burst downward would press on."""

    def __init__(self, rng: np.random.Generator, noise: float, width_noise: float, rate: float):
        self.rng, self.noise, self.width_noise, self.rate = rng, noise, width_noise, rate
        self.left, self.offset = 0, np.zeros(4)

    def __call__(self, action: np.ndarray, active: bool = True, planar: bool = False) -> np.ndarray:
        a = np.array(action, dtype=np.float32, copy=True)
        if not active:
            self.left = 0
            return a
        noisy = self.noise > 0 or self.width_noise > 0
        if self.left == 0 and noisy and self.rng.random() < self.rate:
            self.left = int(self.rng.integers(2, 7))
            scale = [self.noise] * 3 + [self.width_noise]
            self.offset = self.rng.normal(0.0, 1.0, 4) * scale
        if self.left > 0:
            self.left -= 1
            a[:2] += self.offset[:2]
            if not planar:
                a[2] += self.offset[2]
            a[9] = max(0.0, a[9] + self.offset[3])
        return a
