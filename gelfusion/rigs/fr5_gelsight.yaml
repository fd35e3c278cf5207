# Example hardware rig after the paper (Sec. 4 / Appendix B): Fairino FR5 at 100 Hz, a wrist UVC
# camera and two GelSights built on Logitech C270 webcams, all at 30 Hz, synchronised to the
# wrist camera. Values marked MEASURE must be measured on your setup (UMI's latency calibration:
# film a millisecond clock for cameras, command a step and watch the state for the arm).
# The `fr5` robot type is NOT shipped (no SDK here): register an adapter, see
# gelfusion/hardware/robot.py. `gelfusion sensors --config fr5_gelsight` (or a copy of this file)
# checks the cameras without the robot.
name: fr5_gelsight
rate_hz: 10
cameras:
  camera0_rgb:
    device: "UVC Camera"      # V4L2 name under /sys/class/video4linux/*/name (or 0, /dev/video0)
    width: 640
    height: 480
    fps: 30
    latency_s: 0.10           # MEASURE
  gel_left_rgb:
    device: "/dev/v4l/by-id/usb-046d_0825_LEFT-video-index0"   # stable path per USB port
    width: 640
    height: 480
    fps: 30
    latency_s: 0.08           # MEASURE
    gelsight:
      crop: [40, 40, 80, 80]  # top, bottom, left, right pixels outside the gel
      size: [224, 224]        # the preset's tactile size
      background: calib/gel_left_bg.png   # `gelfusion sensors --capture-background`
  gel_right_rgb:
    device: "/dev/v4l/by-id/usb-046d_0825_RIGHT-video-index0"
    width: 640
    height: 480
    fps: 30
    latency_s: 0.08           # MEASURE
    gelsight:
      crop: [40, 40, 80, 80]
      size: [224, 224]
      background: calib/gel_right_bg.png
robot:
  type: fr5                   # your registered adapter; other fields go to its factory
  ip: 192.168.58.2
  latency_s: 0.02             # MEASURE: state age when it reaches the host
  gripper_latency_s: 0.05     # MEASURE
runner:
  control_hz: 100
  exec_latency_s: 0.10        # MEASURE: command-to-motion delay
  ensemble: false
sync:
  tolerance_s: 0.04           # a bit over one 30 Hz frame period
safety:
  workspace_min: [-0.60, -0.40, 0.05]   # robot base frame, metres: SET FOR YOUR TABLE
  workspace_max: [-0.20, 0.40, 0.45]
  max_linear_speed: 0.15
  max_angular_speed: 0.8
  gripper_min: 0.0
  gripper_max: 0.08
  max_gripper_force: 20.0
  sensor_timeout_s: 0.2
  robot_timeout_s: 0.05
  policy_timeout_s: 1.5       # 2 Hz inference on a 4060 Ti
