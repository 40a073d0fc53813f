<!--
  ballbot_humanoid.xml - a primitive-geom stand-in for Enchanted Tools' Miroki (thesis ch. 3):
  1.15 m tall, 30.0 kg, a trunk standing on one ball driven by three omniwheels, a 3-DOF neck,
  two 1-DOF ears and two 7-DOF arms. Every dimension, mass, range and gain is explained in
  docs/model.md; every name used by code is listed in ballbot_lab/humanoid/constants.py.

  Frame conventions: the robot faces +x, left = +y, z up. The base frame origin is the ball
  centre, so the upright standing pose has the root free joint at (0, 0, BALL_RADIUS = 0.115).
  Arm joint axes are mirrored (right axis = (-ax, ay, -az) of the left one), so the same joint
  values give geometrically mirrored poses on both arms.
  No sensors here: contact sensors are added per body programmatically (MjSpec).
-->
<mujoco model="ballbot_humanoid">
  <!-- radians everywhere: a degree default would silently shrink the ranges 57x. -->
  <compiler angle="radian" autolimits="true" inertiafromgeom="true"/>

  <!-- 200 Hz default; the simulator overrides the timestep (0.02 s and 0.005 s are both tested). -->
  <option timestep="0.005" integrator="implicitfast"/>

  <default>
    <!-- The floor: contype 1 / conaffinity 2. -->
    <geom contype="1" conaffinity="2" friction="0.9 0.005 0.0001"/>
    <!-- Robot geoms: contype 2 / conaffinity 1. Robot-robot: (2&1)|(2&1) = 0, never collide.
         Robot-floor: (2&2) = 2, always collide. -->
    <default class="robot">
      <geom contype="2" conaffinity="1" condim="3" friction="0.9 0.005 0.0001" rgba="0.92 0.92 0.95 1"/>
      <default class="wheel">
        <geom rgba="0.2 0.2 0.2 1"/>
      </default>
      <default class="arm">
        <geom rgba="0.85 0.85 0.9 1"/>
        <joint type="hinge" damping="0.1" armature="0.02"/>
        <default class="shoulder">
          <joint armature="0.05"/>
        </default>
        <default class="elbow">
          <joint armature="0.03"/>
        </default>
        <default class="wrist">
          <joint armature="0.02"/>
        </default>
      </default>
      <!-- Neck and ears: held at 0 by equality constraints; damping + armature make the soft
           constraint stiffer in effect during impacts. -->
      <default class="held">
        <joint type="hinge" damping="2.0" armature="0.05"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" rgba="0.6 0.65 0.7 1"/>

    <!-- base: lower trunk / wheel housing; its origin is the ball centre. -->
    <body name="base" pos="0 0 0.115" childclass="robot">
      <freejoint name="root"/>
      <geom name="base_housing" type="cylinder" size="0.17 0.055" pos="0 0 0.19" mass="7.0"/>

      <!-- ball: unpowered drive = damped ball joint relative to the trunk. -->
      <body name="ball" pos="0 0 0">
        <joint name="ball_joint" type="ball" damping="0.5" armature="0.01"/>
        <geom name="ball_geom" type="sphere" size="0.115" mass="2.5" rgba="0.3 0.3 0.35 1"/>
      </body>

      <!-- omniwheels: 120 deg apart in azimuth, contact point 45 deg from the top of the ball,
           centre at distance R_ball + R_wheel = 0.16 from the ball centre, wheel axis (local z)
           along the polar tangent e_theta so the wheel rolls along the ball's azimuthal
           direction. Geometrically tangent to the ball; contact is excluded by the bits. -->
      <body name="wheel_0" pos="0.113137 0 0.113137" zaxis="0.707107 0 -0.707107">
        <geom name="wheel_0_geom" class="wheel" type="cylinder" size="0.045 0.015" mass="0.4"/>
      </body>
      <body name="wheel_1" pos="-0.056569 0.097980 0.113137" zaxis="-0.353553 0.612372 -0.707107">
        <geom name="wheel_1_geom" class="wheel" type="cylinder" size="0.045 0.015" mass="0.4"/>
      </body>
      <body name="wheel_2" pos="-0.056569 -0.097980 0.113137" zaxis="-0.353553 -0.612372 -0.707107">
        <geom name="wheel_2_geom" class="wheel" type="cylinder" size="0.045 0.015" mass="0.4"/>
      </body>

      <!-- trunk: fixed segments (no joint), floor z 0.36 .. 0.84 -->
      <body name="torso_lower" pos="0 0 0.245">
        <geom name="torso_lower_geom" type="cylinder" size="0.15 0.12" pos="0 0 0.12" mass="6.0"/>

        <body name="torso_upper" pos="0 0 0.24">
          <geom name="torso_upper_geom" type="cylinder" size="0.16 0.10" pos="0 0 0.10" mass="5.0"/>
          <geom name="shoulder_bar" type="box" size="0.07 0.16 0.04" pos="0 0 0.20" mass="0.6"/>

          <!-- neck: yaw (z) -> pitch (y) -> roll (x), all held at 0 -->
          <body name="neck_yaw" pos="0 0 0.24">
            <joint name="neck_yaw" class="held" axis="0 0 1" range="-1.5708 1.5708"/>
            <geom name="neck_yaw_geom" type="cylinder" size="0.04 0.02" pos="0 0 0.02" mass="0.25"/>
            <body name="neck_pitch" pos="0 0 0.05">
              <joint name="neck_pitch" class="held" axis="0 1 0" range="-0.5236 0.5236"/>
              <geom name="neck_pitch_geom" type="sphere" size="0.035" mass="0.25"/>
              <body name="head" pos="0 0 0.02">
                <joint name="neck_roll" class="held" axis="1 0 0" range="-0.3491 0.3491"/>
                <!-- head top = 0.91 + 0.12 + 0.12 = 1.15 m = ROBOT_HEIGHT -->
                <geom name="head_geom" type="ellipsoid" size="0.12 0.13 0.12" pos="0 0 0.12" mass="2.5"/>
                <body name="ear_left" pos="0 0.115 0.15">
                  <joint name="ear_left_joint" class="held" axis="1 0 0" range="-0.7854 0.7854"/>
                  <geom name="ear_left_geom" type="ellipsoid" size="0.03 0.012 0.05" pos="0 0.01 0.03" mass="0.1"/>
                </body>
                <body name="ear_right" pos="0 -0.115 0.15">
                  <joint name="ear_right_joint" class="held" axis="-1 0 0" range="-0.7854 0.7854"/>
                  <geom name="ear_right_geom" type="ellipsoid" size="0.03 0.012 0.05" pos="0 -0.01 0.03" mass="0.1"/>
                </body>
              </body>
            </body>
          </body>

          <!-- LEFT ARM (+y). Shoulder centre at floor z 0.80, y +0.21. -->
          <body name="left_shoulder_link" pos="0 0.21 0.20" childclass="arm">
            <joint name="left_shoulder_sagittal" class="shoulder" axis="0 1 0" range="-3.14159 1.5708"/>
            <geom name="left_shoulder_geom" type="sphere" size="0.045" mass="0.4"/>
            <body name="left_upper_arm_link">
              <joint name="left_shoulder_frontal" class="shoulder" axis="1 0 0" range="-0.35 2.8"/>
              <geom name="left_upper_arm_geom" type="capsule" fromto="0 0 0 0 0 -0.10" size="0.035" mass="0.4"/>
              <body name="left_upper_arm_twist_link" pos="0 0 -0.10">
                <joint name="left_shoulder_transversal" class="shoulder" axis="0 0 1" range="-1.5708 1.5708"/>
                <geom name="left_upper_arm_twist_geom" type="capsule" fromto="0 0 0 0 0 -0.12" size="0.035" mass="0.4"/>
                <body name="left_forearm_link" pos="0 0 -0.12">
                  <joint name="left_elbow" class="elbow" axis="0 -1 0" range="0 2.5"/>
                  <geom name="left_forearm_geom" type="capsule" fromto="0 0 0 0 0 -0.10" size="0.03" mass="0.35"/>
                  <body name="left_wrist_1_link" pos="0 0 -0.10">
                    <joint name="left_wrist_1" class="wrist" axis="0 0 1" range="-1.5708 1.5708"/>
                    <geom name="left_wrist_1_geom" type="capsule" fromto="0 0 0 0 0 -0.10" size="0.03" mass="0.3"/>
                    <body name="left_wrist_2_link" pos="0 0 -0.10">
                      <joint name="left_wrist_2" class="wrist" axis="0 -1 0" range="-1.0 1.0"/>
                      <geom name="left_wrist_2_geom" type="sphere" size="0.03" mass="0.1"/>
                      <body name="left_hand">
                        <joint name="left_wrist_3" class="wrist" axis="1 0 0" range="-0.6 0.6"/>
                        <geom name="left_hand_geom" type="box" size="0.04 0.015 0.035" pos="-0.0063 0 -0.05" mass="0.2"/>
                        <body name="left_fingers" pos="-0.0063 0 -0.085">
                          <geom name="left_fingers_geom" type="box" size="0.035 0.012 0.025" pos="0 0 -0.025" mass="0.06"/>
                        </body>
                        <body name="left_thumb" pos="0.0337 0 -0.04">
                          <geom name="left_thumb_geom" type="capsule" fromto="0 0 0 0.015 0 -0.04" size="0.01" mass="0.04"/>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>

          <!-- RIGHT ARM (-y): mirror of the left arm, axes (ax, ay, az) -> (-ax, ay, -az). -->
          <body name="right_shoulder_link" pos="0 -0.21 0.20" childclass="arm">
            <joint name="right_shoulder_sagittal" class="shoulder" axis="0 1 0" range="-3.14159 1.5708"/>
            <geom name="right_shoulder_geom" type="sphere" size="0.045" mass="0.4"/>
            <body name="right_upper_arm_link">
              <joint name="right_shoulder_frontal" class="shoulder" axis="-1 0 0" range="-0.35 2.8"/>
              <geom name="right_upper_arm_geom" type="capsule" fromto="0 0 0 0 0 -0.10" size="0.035" mass="0.4"/>
              <body name="right_upper_arm_twist_link" pos="0 0 -0.10">
                <joint name="right_shoulder_transversal" class="shoulder" axis="0 0 -1" range="-1.5708 1.5708"/>
                <geom name="right_upper_arm_twist_geom" type="capsule" fromto="0 0 0 0 0 -0.12" size="0.035" mass="0.4"/>
                <body name="right_forearm_link" pos="0 0 -0.12">
                  <joint name="right_elbow" class="elbow" axis="0 -1 0" range="0 2.5"/>
                  <geom name="right_forearm_geom" type="capsule" fromto="0 0 0 0 0 -0.10" size="0.03" mass="0.35"/>
                  <body name="right_wrist_1_link" pos="0 0 -0.10">
                    <joint name="right_wrist_1" class="wrist" axis="0 0 -1" range="-1.5708 1.5708"/>
                    <geom name="right_wrist_1_geom" type="capsule" fromto="0 0 0 0 0 -0.10" size="0.03" mass="0.3"/>
                    <body name="right_wrist_2_link" pos="0 0 -0.10">
                      <joint name="right_wrist_2" class="wrist" axis="0 -1 0" range="-1.0 1.0"/>
                      <geom name="right_wrist_2_geom" type="sphere" size="0.03" mass="0.1"/>
                      <body name="right_hand">
                        <joint name="right_wrist_3" class="wrist" axis="-1 0 0" range="-0.6 0.6"/>
                        <geom name="right_hand_geom" type="box" size="0.04 0.015 0.035" pos="-0.0063 0 -0.05" mass="0.2"/>
                        <body name="right_fingers" pos="-0.0063 0 -0.085">
                          <geom name="right_fingers_geom" type="box" size="0.035 0.012 0.025" pos="0 0 -0.025" mass="0.06"/>
                        </body>
                        <body name="right_thumb" pos="0.0337 0 -0.04">
                          <geom name="right_thumb_geom" type="capsule" fromto="0 0 0 0.015 0 -0.04" size="0.01" mass="0.04"/>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- "All other joints held" (thesis ch. 3): neck and ears fixed at their qpos0 (= 0). -->
  <equality>
    <joint name="hold_neck_yaw" joint1="neck_yaw" polycoef="0 0 0 0 0"/>
    <joint name="hold_neck_pitch" joint1="neck_pitch" polycoef="0 0 0 0 0"/>
    <joint name="hold_neck_roll" joint1="neck_roll" polycoef="0 0 0 0 0"/>
    <joint name="hold_ear_left" joint1="ear_left_joint" polycoef="0 0 0 0 0"/>
    <joint name="hold_ear_right" joint1="ear_right_joint" polycoef="0 0 0 0 0"/>
  </equality>

  <!-- 14 position servos; ctrlrange = joint range. kv is integrated implicitly (implicitfast). -->
  <actuator>
    <position name="left_shoulder_sagittal_act" joint="left_shoulder_sagittal" kp="150" kv="10" ctrlrange="-3.14159 1.5708" forcerange="-40 40"/>
    <position name="left_shoulder_frontal_act" joint="left_shoulder_frontal" kp="150" kv="10" ctrlrange="-0.35 2.8" forcerange="-40 40"/>
    <position name="left_shoulder_transversal_act" joint="left_shoulder_transversal" kp="80" kv="5" ctrlrange="-1.5708 1.5708" forcerange="-25 25"/>
    <position name="left_elbow_act" joint="left_elbow" kp="80" kv="5" ctrlrange="0 2.5" forcerange="-25 25"/>
    <position name="left_wrist_1_act" joint="left_wrist_1" kp="20" kv="1" ctrlrange="-1.5708 1.5708" forcerange="-5 5"/>
    <position name="left_wrist_2_act" joint="left_wrist_2" kp="20" kv="1" ctrlrange="-1.0 1.0" forcerange="-5 5"/>
    <position name="left_wrist_3_act" joint="left_wrist_3" kp="20" kv="1" ctrlrange="-0.6 0.6" forcerange="-5 5"/>
    <position name="right_shoulder_sagittal_act" joint="right_shoulder_sagittal" kp="150" kv="10" ctrlrange="-3.14159 1.5708" forcerange="-40 40"/>
    <position name="right_shoulder_frontal_act" joint="right_shoulder_frontal" kp="150" kv="10" ctrlrange="-0.35 2.8" forcerange="-40 40"/>
    <position name="right_shoulder_transversal_act" joint="right_shoulder_transversal" kp="80" kv="5" ctrlrange="-1.5708 1.5708" forcerange="-25 25"/>
    <position name="right_elbow_act" joint="right_elbow" kp="80" kv="5" ctrlrange="0 2.5" forcerange="-25 25"/>
    <position name="right_wrist_1_act" joint="right_wrist_1" kp="20" kv="1" ctrlrange="-1.5708 1.5708" forcerange="-5 5"/>
    <position name="right_wrist_2_act" joint="right_wrist_2" kp="20" kv="1" ctrlrange="-1.0 1.0" forcerange="-5 5"/>
    <position name="right_wrist_3_act" joint="right_wrist_3" kp="20" kv="1" ctrlrange="-0.6 0.6" forcerange="-5 5"/>
  </actuator>
</mujoco>
