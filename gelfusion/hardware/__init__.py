"""The real-robot path: sensors, time sync, recording, and a safe real-time runner.

camera.py    threaded OpenCV/V4L2 capture with host timestamps (FrameBuffer, ThreadedCapture)
gelsight.py  GelSight on a webcam: crop, resize, background calibration, live tactile features
sync.py      every stream aligned to the main camera's clock (nearest frame, pose slerp)
recorder.py  teleoperated recording into the EpisodeStore (keyboard / gamepad / scripted input)
robot.py     the Robot protocol, PoseCommand / RobotState, the adapter registry
simrig.py    the MuJoCo gripper as a rig (SimWorld, SimRobot): same interfaces as hardware
safety.py    limits, watchdog and e-stop between the runner and the robot (SafeRobot)
schedule.py  time-stamped chunks -> control-rate targets (latency compensation, ensembling)
runner.py    the real-time loop: inference thread, scheduling, safety, measurements
rig.py       rig files (named rigs ship in gelfusion/rigs/) and opening their devices
"""
