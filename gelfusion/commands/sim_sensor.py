"""`gelfusion sim-sensor`: press an object into the simulated GelSight and plot the paper's Fig. 2.

Panels: the static frame at the requested depth, the binarized difference between two frames
while pressing, and the dynamic features (mean, variance of the binarized difference) over a
press-hold-release sequence, next to the privileged penetration map. `PressRig` (a probe on a
mocap body pushed into the left pad of a stiffly held gripper) is also what the sensor tests use.
"""

from __future__ import annotations

import argparse

from gelfusion.commands._args import non_negative_int, output_path

SHAPES = ("sphere", "cube", "screw")


def _add_probe(body, shape: str) -> None:
    """Geoms of a probe whose contact tip is the body origin, pointing along +y (into the pad)."""
    import mujoco

    def add(kind, size, pos, rgba, euler=None):
        geom = body.add_geom(type=kind, size=[*size, 0, 0][:3], pos=pos, rgba=rgba)
        if euler is not None:
            geom.alt.type, geom.alt.euler = mujoco.mjtOrientation.mjORIENTATION_EULER, euler

    g = mujoco.mjtGeom
    if shape == "sphere":  # the real fixture's 4 mm steel ball
        add(g.mjGEOM_SPHERE, [0.002], [0, -0.002, 0], [0.7, 0.7, 0.75, 1])
    elif shape == "cube":  # 6 mm cube pressed face first, turned 30 degrees about the press axis
        add(g.mjGEOM_BOX, [0.003] * 3, [0, -0.003, 0], [0.8, 0.5, 0.2, 1], euler=[0, 0.5236, 0])
    else:  # "screw": M4-like screw across the pad: 1.4 mm core, 1 mm-pitch thread ridges
        grey, across = [0.6, 0.6, 0.6, 1], [0, 1.5708, 0]
        add(g.mjGEOM_CYLINDER, [0.0014, 0.009], [0, -0.002, 0], grey, euler=across)
        for i in range(17):
            x = round(-0.008 + 0.001 * i, 4)
            add(g.mjGEOM_CYLINDER, [0.002, 0.0002], [x, -0.002, 0], grey, euler=across)


def make_press_rig(shape: str = "sphere", size: str = "small", **config_overrides):
    """A GelSight gripper held stiffly, open 30 mm, with a `shape` probe that presses a pad."""
    import numpy as np

    from gelfusion.geometry import matrix_to_rot6d
    from gelfusion.sim.env import DOWN, GelSightGripperEnv, SimConfig

    if shape not in SHAPES:
        from gelfusion.errors import ConfigError

        raise ConfigError(f"--press {shape!r}: expected one of {', '.join(SHAPES)}")

    class PressRig(GelSightGripperEnv):
        """Probe on a mocap body; `press(depth)` puts its tip `depth` metres past a gel surface."""

        task_name = f"press_{shape}"
        width = 0.03

        def build_scene(self, spec):
            _add_probe(spec.worldbody.add_body(name="probe", mocap=True, pos=[0, 0, 1]), shape)

        def initial_width(self, rng):
            return self.width

        def randomize(self, rng):
            # Heavy fingers keep the stiff width servo stable, so the probe sets the indentation.
            for side in ("left", "right"):
                self.model.body_mass[self.body_id(f"{side}_finger")] = 5.0
            self._probe = self.model.body_mocapid[self.body_id("probe")]
            self.data.mocap_pos[self._probe] = (0, 0, 1)

        def hold_action(self) -> np.ndarray:
            pos, _ = self.initial_pose(None)
            return np.concatenate([pos, matrix_to_rot6d(DOWN), [self.width]]).astype(np.float32)

        def place_probe(self, depth: float, side: str = "left", x: float = 0.0, z: float = 0.0):
            """Tip at (x, z) on the pad (TCP frame, m), `depth` past the undeformed gel surface."""
            pos, R = self.initial_pose(None)
            sign = 1.0 if side == "left" else -1.0  # left pad faces -y of the TCP frame
            tip = np.array([x, sign * (self.width / 2 + depth), z])
            flip = np.diag([1.0, sign, sign])  # the probe points along +y (left) or -y (right)
            self.data.mocap_pos[self._probe] = pos + R @ tip
            q = np.empty(4)
            import mujoco

            mujoco.mju_mat2Quat(q, (R @ flip).ravel())
            self.data.mocap_quat[self._probe] = q

        def press(self, depth: float, side: str = "left", x: float = 0.0, z: float = 0.0):
            """Move the probe, run one control step, return (obs, info)."""
            self.place_probe(depth, side, x, z)
            obs, _, _, _, info = self.step(self.hold_action())
            return obs, info

    cfg = SimConfig.for_size(
        size,
        **{
            "gripper_kp": 2e5,
            "gripper_force_limit": 2000.0,
            "coupling_timeconst": 0.01,
            **config_overrides,
        },
    )
    return PressRig(cfg)


def press_sequence(depth_mm: float, steps: tuple[int, int, int, int, int] = (4, 3, 8, 3, 4)):
    """Depth per control step (m): away, ramp in, hold, ramp out, away."""
    import numpy as np

    away, ramp_in, hold, ramp_out, after = steps
    d = depth_mm * 1e-3
    return np.concatenate(
        [
            np.full(away, -1e-3),
            np.linspace(0, d, ramp_in + 1)[1:],
            np.full(hold, d),
            np.linspace(d, 0, ramp_out + 1)[1:] - 1e-4,
            np.full(after, -1e-3),
        ]
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--press", choices=SHAPES, default="sphere", help="object pressed into the left pad"
    )
    parser.add_argument(
        "--depth", type=float, default=1.0, help="indentation depth in mm (0-2, default 1)"
    )
    parser.add_argument(
        "--size",
        choices=("small", "paper"),
        default="paper",
        help="image sizes (paper: 224 px pads)",
    )
    parser.add_argument(
        "--out", default="sim_sensor.png", type=output_path, help="figure path (PNG)"
    )
    parser.add_argument("--seed", type=non_negative_int, default=0, help="sensor-noise seed")
    parser.add_argument(
        "--optics",
        choices=("lambert", "taxim"),
        default="lambert",
        help="lambert: 3 LEDs over the normals (default); taxim: Taxim's real calibration (pip install taxim)",
    )
    parser.epilog = (
        "Example: gelfusion sim-sensor --press sphere --depth 1.2 --out docs/sim_sensor.png. "
        "Static frame, binarized difference while pressing, and F_dyn (mean and variance) over a "
        "press-and-release sequence: the mean rises at contact initiation and at release."
    )


def run(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from gelfusion import schema, tactile
    from gelfusion.errors import ConfigError

    if not 0.0 < args.depth <= 2.0:
        raise ConfigError(f"--depth {args.depth}: expected an indentation in (0, 2] mm")
    from gelfusion.sim.gelsight import GelSightConfig

    rig = make_press_rig(args.press, args.size, gelsight=GelSightConfig(optics=args.optics))
    rig.reset(seed=args.seed)
    frames, forces, pen_at_depth, frame_at_depth = [], [], None, None
    depths = press_sequence(args.depth)
    hold_at = int(np.argmax(depths >= args.depth * 1e-3 - 1e-9))
    for t, d in enumerate(depths):
        obs, info = rig.press(float(d))
        frames.append(obs[schema.GEL_LEFT])
        forces.append(info["gel_left_force"])
        if t == hold_at + 2:
            pen_at_depth, frame_at_depth = info["gel_left_penetration"], obs[schema.GEL_LEFT]
    rig.close()
    frames = np.stack(frames)  # (T, h, w, 3) uint8
    fdyn = tactile.dynamic_features(frames)  # (T-1, 2)
    ramp = 5  # inside the ramp-in (steps 4-6): the difference between two frames while pressing
    diff = tactile.binarized_difference(frames[ramp - 1], frames[ramp])
    mask = tactile.contact_mask(frame_at_depth, frames[0])

    fig = plt.figure(figsize=(13, 3.4), dpi=110)
    gs = fig.add_gridspec(1, 5, width_ratios=[1, 1, 1, 1, 2.2])
    panels = [
        (frames[0], "background (no contact)"),
        (frame_at_depth, f"(b) static frame: {args.press}, {args.depth:g} mm"),
        (diff, f"(c) binarized difference, steps {ramp - 1}->{ramp}"),
        (pen_at_depth * 1e3, "penetration (mm, privileged)"),
    ]
    for i, (img, title) in enumerate(panels):
        ax = fig.add_subplot(gs[0, i])
        ax.imshow(img, cmap="gray" if img.ndim == 2 else None)
        if i == 1 and mask.any():
            ax.contour(mask, levels=[0.5], colors="w", linewidths=0.6)
        ax.set_title(title, fontsize=8)
        ax.axis("off")
    ax = fig.add_subplot(gs[0, 4])
    t = np.arange(1, len(frames))
    ax.plot(t, fdyn[:, 0], "o-", ms=3, label="mean of binarized difference")
    ax.plot(t, fdyn[:, 1], "s-", ms=3, label="variance")
    ax.set_xlabel("control step (10 Hz)")
    ax.set_title("(d) dynamic features over press-hold-release", fontsize=8)
    ax2 = ax.twinx()
    ax2.plot(np.arange(len(depths)), np.maximum(depths, 0) * 1e3, "k:", lw=1, label="depth (mm)")
    ax2.set_ylabel("commanded depth (mm)", fontsize=8)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(args.out)
    print(
        f"wrote {args.out}: {args.press} {args.depth:g} mm, peak normal force {max(forces):.2f} N, "
        f"contact area {tactile.contact_area(mask):.3f} of the pad, force proxy "
        f"{float(tactile.force_proxy(frame_at_depth, frames[0])):.3f}"
    )
    return 0
