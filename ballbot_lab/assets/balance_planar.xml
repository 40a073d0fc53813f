<!--
  balance_planar.xml - chapter 5 "linear model" as the thesis builds it: one virtual actuator per
  plane (roll, pitch, yaw of the ball, thesis 5.2.2), each a hinge, the three hinges in series
  between the trunk and the ball (docs/balance_model.md, section planar).

  The ball body carries three hinge joints, which MuJoCo composes in the order written:
  ball_roll_joint about trunk x, then ball_pitch_joint about y as turned by the roll angle, then
  ball_yaw_joint about z as turned by roll and pitch (the ball's own z axis). So only the roll
  axis is fixed to the trunk: the pitch and yaw actuation frames rotate with the ball, the
  mechanism the thesis blames for the planar model's failure (section 5.4). After the ball has
  rolled 90 deg sideways the "pitch" hinge spins it about the vertical and the "yaw" hinge rolls
  it along x; at 90 deg of pitch the roll and yaw hinges coincide (gimbal lock).
  The ball's centre is the trunk origin (hinge anchors there): fixed ball-body distance, no
  ball-body contact, no joint friction. Each hinge has an armature (rotor inertia) of
  0.001 kg m^2, 8 % of the ball's 0.0132: at gimbal lock the ball alone leaves the chain a
  motion without inertia (roll one way, yaw the other), MuJoCo's mass matrix turns singular and
  the step fails; the armature is what a real chain's motors or gimbal rings give it. Everything
  else (trunk, ball, drive masses, floor, servos) is balance_planar_fixed.xml's, the trunk-fixed
  variant, so the two differ only in the actuation frames and that armature.
-->
<mujoco model="balance_planar">
  <include file="balance_common.xml"/>

  <worldbody>
    <body name="trunk" pos="0 0 0.115">
      <freejoint name="trunk_root"/>
      <geom name="trunk_geom" class="trunk"/>

      <body name="drive_0" pos="0.113137 0 0.113137" xyaxes="-0.707107 0 -0.707107 0 -1 0">
        <geom name="drive_0_geom" class="wheel" type="cylinder" size="0.045 0.012" mass="0.4"/>
      </body>
      <body name="drive_1" pos="-0.056569 0.097980 0.113137" xyaxes="0.353553 -0.612372 -0.707107 0.866025 0.5 0">
        <geom name="drive_1_geom" class="wheel" type="cylinder" size="0.045 0.012" mass="0.4"/>
      </body>
      <body name="drive_2" pos="-0.056569 -0.097980 0.113137" xyaxes="0.353553 0.612372 -0.707107 -0.866025 0.5 0">
        <geom name="drive_2_geom" class="wheel" type="cylinder" size="0.045 0.012" mass="0.4"/>
      </body>

      <body name="ball" pos="0 0 0">
        <joint name="ball_roll_joint" type="hinge" axis="1 0 0" armature="0.001"/>
        <joint name="ball_pitch_joint" type="hinge" axis="0 1 0" armature="0.001"/>
        <joint name="ball_yaw_joint" type="hinge" axis="0 0 1" armature="0.001"/>
        <geom name="ball_geom" class="ball"/>
      </body>
    </body>
  </worldbody>

  <!-- ctrl = desired hinge rate (rad/s), the same servos as balance_planar_fixed.xml: kv 40,
       ctrlrange 13 rad/s (1.5 m/s of ball speed), roll and pitch torque limited to 10 N m, yaw
       unlimited. -->
  <actuator>
    <velocity name="ball_roll" joint="ball_roll_joint" kv="40" ctrlrange="-13 13" forcelimited="true" forcerange="-10 10"/>
    <velocity name="ball_pitch" joint="ball_pitch_joint" kv="40" ctrlrange="-13 13" forcelimited="true" forcerange="-10 10"/>
    <velocity name="ball_yaw" joint="ball_yaw_joint" kv="40" ctrlrange="-13 13"/>
  </actuator>
</mujoco>
