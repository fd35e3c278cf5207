# The simulated rig: MuJoCo floating GelSight gripper on a task scene, run in real time behind the
# same Robot / camera interfaces as hardware. `gelfusion deploy --policy P --rig sim`.
name: sim
rate_hz: 10                 # dataset / policy step rate (the sim tasks' demonstrations are 10 Hz)
robot:
  type: sim
  task: wipe                # wipe | insertion | chip_pick | base
  size: small               # image sizes of the policy preset: small (96/64 px) or paper (224 px)
  seed: 0
  world_hz: 20              # physics + camera frames per second (real time)
  latency_s: 0.0            # state stamped when the sim step finishes: no transport latency
  gripper_latency_s: 0.0
runner:
  control_hz: 50            # command rate; the world applies the newest target at each step
  exec_latency_s: 0.05      # about one world step from command to motion
  ensemble: false
sync:
  tolerance_s: 0.075        # 1.5 world steps
safety:
  workspace_min: [-0.35, -0.25, 0.0]
  workspace_max: [0.35, 0.25, 0.35]
  max_linear_speed: 0.3     # m/s
  max_angular_speed: 1.5    # rad/s
  gripper_min: 0.0
  gripper_max: 0.09
  max_gripper_force: 40.0   # N (the sim's finger actuator limit)
  sensor_timeout_s: 1.0     # loose: the simulator shares a (possibly busy) CPU with the policy
  robot_timeout_s: 1.0
  policy_timeout_s: 5.0     # CPU inference of a small preset takes ~0.1-1 s
