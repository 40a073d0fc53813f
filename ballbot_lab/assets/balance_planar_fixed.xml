<!--
  balance_planar_fixed.xml - ours: the thesis' "linear model" (three decoupled planes, one
  virtual actuator each) with the actuation frames fixed to the trunk, so the planes stay
  decoupled at any ball rotation (docs/balance_model.md, section planar_fixed). The thesis' own
  model, whose actuation frames turn with the ball, is balance_planar.xml.

  The ball hangs from the trunk on a ball joint at the trunk origin (= ball centre): the
  ball-body distance is fixed and there is no ball-body contact, so no slip and no friction
  there. Three velocity actuators on a site transmission (site on the ball, refsite on the
  trunk) drive the ball's angular velocity relative to the trunk, expressed in the trunk frame:
  ball_roll about trunk x, ball_pitch about trunk y, ball_yaw about trunk z. Trunk-fixed axes
  keep the three planes decoupled at any ball rotation (the hinge chain of balance_planar.xml
  does not: the ball spins without bound and the later hinges' axes turn with it).
  The drive masses (3 x 0.4 kg, no joint, no contact) sit where the wheel paradigms have their
  omniwheels, so all four models have the same mass distribution.
-->
<mujoco model="balance_planar_fixed">
  <include file="balance_common.xml"/>

  <worldbody>
    <body name="trunk" pos="0 0 0.115">
      <freejoint name="trunk_root"/>
      <geom name="trunk_geom" class="trunk"/>
      <site name="trunk_ball_ref" pos="0 0 0" size="0.01"/>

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
        <joint name="ball_joint" type="ball"/>
        <geom name="ball_geom" class="ball"/>
        <site name="ball_site" pos="0 0 0" size="0.01"/>
      </body>
    </body>
  </worldbody>

  <!-- ctrl = desired ball angular velocity relative to the trunk (rad/s) about trunk x, y, z.
       13 rad/s x 0.115 m = 1.5 m/s of ball speed on the floor at the action limit.
       kv 40 N m s/rad. Roll and pitch torque limited to 10 N m (as the wheel models' motors):
       unlimited, a commanded step spins the ball faster than the floor's friction can follow (0.3 m/s
       of slip for a 1 rad/s step, 0.8 m/s at the limit), breaking the planar model's no-slip
       assumption; at 10 N m the slip stays under 0.07 m/s. Yaw is left unlimited: it turns the trunk
       against the floor's torsional friction, where a limit only slows the servo (0.13 instead of
       1.0 rad/s after 0.5 s). -->
  <actuator>
    <velocity name="ball_roll" site="ball_site" refsite="trunk_ball_ref" gear="0 0 0 1 0 0" kv="40" ctrlrange="-13 13" forcelimited="true" forcerange="-10 10"/>
    <velocity name="ball_pitch" site="ball_site" refsite="trunk_ball_ref" gear="0 0 0 0 1 0" kv="40" ctrlrange="-13 13" forcelimited="true" forcerange="-10 10"/>
    <velocity name="ball_yaw" site="ball_site" refsite="trunk_ball_ref" gear="0 0 0 0 0 1" kv="40" ctrlrange="-13 13"/>
  </actuator>
</mujoco>
