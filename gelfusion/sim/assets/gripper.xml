<!--
  Floating parallel gripper with two GelSight pads and a wrist camera (gelfusion simulation).

  Frames (metres): the gripper body's origin is the tool centre point (TCP), midway between the
  two gel surfaces at the pads' centre; +z points from the wrist to the fingertips, the fingers
  open along +-y. The body is welded to the mocap body "target" through a softened weld, so it
  follows a 6-DoF pose target like an impedance-controlled arm: pressing the target into a
  surface gives a force that grows with the commanded depth. The fingers are coupled slide joints
  driven by one position actuator on the gap between the gel surfaces ("width"), force limited.

  Each pad is a soft contact layer (priority 2, so its solref/solimp apply to its contacts).
  Behind each pad an orthographic depth camera looks out through it; the finger's own geoms are in
  a geom group of their own (3 left, 4 right) so the sensor can hide them.

  Tasks add their objects to this model's mujoco.MjSpec (GelSightGripperEnv.build_scene, see
  gelfusion/sim/env.py and the scene.py of each task in gelfusion/sim/tasks/).
-->
<mujoco model="gelfusion_gripper">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10" noslip_iterations="4"/>
  <statistic extent="1" center="0 0 0.2"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="640" offheight="640" fovy="45"/>
    <map znear="0.005" zfar="5"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.3 0.3 0.3" specular="0.05 0.05 0.05"/>
  </visual>

  <default>
    <!-- Rigid contacts stiffer than MuJoCo's default (0.02 s), so light objects do not sink mm deep. -->
    <geom solref="0.004 1" solimp="0.95 0.99 0.001"/>
    <default class="gripper">
      <geom contype="1" conaffinity="1" friction="1 0.005 0.0001" density="0" group="2"
            rgba="0.25 0.25 0.28 1"/>
    </default>
    <default class="gel">
      <!-- Soft contact: a 4 mm ball sinks ~1 mm at ~2 N, as a real gel (tests/test_sim_env.py). -->
      <geom type="box" size="0.012 0.002 0.012" pos="0 0.002 0" priority="2" condim="4"
            friction="1.5 0.01 0.001" solref="0.005 1" solimp="0.5 0.95 0.003 0.5 2"
            rgba="0.75 0.75 0.78 1" density="0"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.32 0.34 0.36" rgb2="0.38 0.40 0.42"
             width="256" height="256"/>
    <material name="ground" texture="grid" texrepeat="8 8" reflectance="0"/>
  </asset>

  <worldbody>
    <light name="sun" directional="true" pos="0 0 2" dir="0.2 0.3 -1" diffuse="0.45 0.45 0.45"
           specular="0.1 0.1 0.1" castshadow="false"/>
    <geom name="ground" type="plane" size="2 2 0.05" material="ground" contype="1" conaffinity="1"/>

    <body name="target" mocap="true" pos="0 0 0.3" quat="0 1 0 0"/>

    <body name="gripper" pos="0 0 0.3" quat="0 1 0 0" gravcomp="1">
      <freejoint name="gripper_free"/>
      <inertial pos="0 0 -0.06" mass="1.0" diaginertia="0.004 0.004 0.002"/>
      <site name="tcp" pos="0 0 0" size="0.003" rgba="1 0 0 0.5" group="5"/>
      <geom name="palm" class="gripper" type="box" pos="0 0 -0.066" size="0.018 0.06 0.011"/>
      <geom name="wrist" class="gripper" type="cylinder" pos="0 0 -0.095" size="0.03 0.018"/>
      <geom name="camera_mount" class="gripper" type="box" pos="0.05 0 -0.105" size="0.02 0.014 0.008"/>
      <camera name="wrist" pos="0.062 0 -0.095" xyaxes="0 1 0 0.9397 0 0.3420" fovy="90"/>

      <body name="left_finger" gravcomp="1">
        <inertial pos="0 0.01 -0.02" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
        <joint name="left_finger" type="slide" axis="0 1 0" range="0 0.045" damping="20"/>
        <geom name="left_gel" class="gel" group="3"/>
        <geom name="left_backing" class="gripper" type="box" group="3" pos="0 0.009 -0.02"
              size="0.014 0.005 0.034"/>
        <camera name="left_gel_depth" pos="0 0.03 0" xyaxes="-1 0 0 0 0 1" projection="orthographic"
                fovy="0.024"/>
        <site name="left_gel_surface" pos="0 0 0" size="0.002" group="5"/>
      </body>
      <body name="right_finger" gravcomp="1">
        <inertial pos="0 -0.01 -0.02" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
        <joint name="right_finger" type="slide" axis="0 -1 0" range="0 0.045" damping="20"/>
        <geom name="right_gel" class="gel" group="4" pos="0 -0.002 0"/>
        <geom name="right_backing" class="gripper" type="box" group="4" pos="0 -0.009 -0.02"
              size="0.014 0.005 0.034"/>
        <camera name="right_gel_depth" pos="0 -0.03 0" xyaxes="1 0 0 0 0 1" projection="orthographic"
                fovy="0.024"/>
        <site name="right_gel_surface" pos="0 0 0" size="0.002" group="5"/>
      </body>
    </body>
  </worldbody>

  <contact>
    <exclude body1="left_finger" body2="gripper"/>
    <exclude body1="right_finger" body2="gripper"/>
  </contact>

  <equality>
    <!-- Compliant coupling to the pose target; solref is overwritten from SimConfig. -->
    <weld name="coupling" body1="target" body2="gripper" solref="0.02 1" solimp="0.9 0.95 0.001"/>
    <joint name="finger_sync" joint1="left_finger" joint2="right_finger" polycoef="0 1 0 0 0"
           solref="0.004 1" solimp="0.95 0.99 0.001"/>
  </equality>

  <tendon>
    <fixed name="width">
      <joint joint="left_finger" coef="1"/>
      <joint joint="right_finger" coef="1"/>
    </fixed>
  </tendon>

  <actuator>
    <!-- Gap between the gel surfaces (m); kp and the force limit are set from SimConfig. -->
    <position name="width" tendon="width" kp="1000" ctrlrange="0 0.09" forcerange="-40 40"/>
  </actuator>

  <sensor>
  </sensor>
</mujoco>
