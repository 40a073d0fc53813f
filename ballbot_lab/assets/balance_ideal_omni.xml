<!--
  balance_ideal_omni.xml - our ideal omniwheels: spheres on ball joints driven
  about their axle only
  (docs/balance_model.md, section ideal_omni).

  Our exact-omniwheel model (not in the thesis): each wheel is a sphere (radius 0.045 m) on a
  BALL joint at the wheel centre. A velocity actuator on a site transmission (site on the
  wheel, refsite on the trunk, both with z along the axle, gear 0 0 0 0 0 1) drives only the
  rotation about the trunk-fixed axle; the two other rotations are free. Rotation about the
  axis e_phi lets the contact point move freely along e_theta (the passive roller direction),
  rotation about n_k is a free spin at the contact. Isotropic friction 1.0, condim 3: the
  only constrained contact velocity is the driven one, with stock MuJoCo.

  Wheel k (k = 0, 1, 2) sits at azimuth 120 k deg and touches the ball 45 deg from its top; its
  centre is 0.16 m (= ball radius 0.115 + wheel radius 0.045) from the ball centre along the
  contact direction n_k. Wheel frame (xyaxes): x = -n_k (towards the ball centre), z = the
  axle u_k = -e_theta_k (in the meridian plane, pointing up and in), y = z cross x.
  Sign convention: positive wheel speed = right-handed about u_k; the rim at the contact then
  moves clockwise seen from above (-e_phi_k) and drags the ball surface with it, so +1 rad/s on
  all three wheels spins the ball about -z relative to the trunk and the trunk yaws +z.
-->
<mujoco model="balance_ideal_omni">
  <include file="balance_common.xml"/>

  <worldbody>
    <body name="ball" pos="0 0 0.115">
      <freejoint name="ball_root"/>
      <geom name="ball_geom" class="ball"/>
    </body>

    <body name="trunk" pos="0 0 0.115">
      <freejoint name="trunk_root"/>
      <geom name="trunk_geom" class="trunk"/>

      <site name="wheel_0_axle" pos="0.113137 0 0.113137" xyaxes="-0.707107 0 -0.707107 0 -1 0" size="0.005"/>
      <body name="wheel_0" pos="0.113137 0 0.113137" xyaxes="-0.707107 0 -0.707107 0 -1 0">
        <joint name="wheel_0_joint" type="ball" armature="0.005"/>
        <geom name="wheel_0_geom" class="wheel" type="sphere" size="0.045" mass="0.4"/>
        <site name="wheel_0_site" size="0.005"/>
      </body>

      <site name="wheel_1_axle" pos="-0.056569 0.097980 0.113137" xyaxes="0.353553 -0.612372 -0.707107 0.866025 0.5 0" size="0.005"/>
      <body name="wheel_1" pos="-0.056569 0.097980 0.113137" xyaxes="0.353553 -0.612372 -0.707107 0.866025 0.5 0">
        <joint name="wheel_1_joint" type="ball" armature="0.005"/>
        <geom name="wheel_1_geom" class="wheel" type="sphere" size="0.045" mass="0.4"/>
        <site name="wheel_1_site" size="0.005"/>
      </body>

      <site name="wheel_2_axle" pos="-0.056569 -0.097980 0.113137" xyaxes="0.353553 0.612372 -0.707107 -0.866025 0.5 0" size="0.005"/>
      <body name="wheel_2" pos="-0.056569 -0.097980 0.113137" xyaxes="0.353553 0.612372 -0.707107 -0.866025 0.5 0">
        <joint name="wheel_2_joint" type="ball" armature="0.005"/>
        <geom name="wheel_2_geom" class="wheel" type="sphere" size="0.045" mass="0.4"/>
        <site name="wheel_2_site" size="0.005"/>
      </body>
    </body>
  </worldbody>

  <contact>
    <pair name="wheel_0_ball" geom1="wheel_0_geom" geom2="ball_geom" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="wheel_1_ball" geom1="wheel_1_geom" geom2="ball_geom" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="wheel_2_ball" geom1="wheel_2_geom" geom2="ball_geom" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
  </contact>

  <!-- ctrl = wheel speed about its axle (rad/s). 25 rad/s: a ball speed of 1.59 m/s on the
       floor in the wheels' least favourable direction (1.5 m/s needs 23.6 rad/s).
       kv 5 N m s/rad with the wheel joints' armature 0.005 kg m^2 (reflected rotor inertia):
       implicitfast integrates kv against the wheel's own inertia only, not through the
       contacts, so kv * timestep must stay within a few times that inertia or the wheel
       decouples from the ball (docs/balance_model.md, "Actuators").
       forcerange 10 N m: a geared drive's peak torque, about twice what the wheel-ball friction
       transmits at rest (1.0 x 128 N x 0.045 m); without it full-range step commands throw the
       ball out from under the trunk. -->
  <actuator>
    <velocity name="wheel_0" site="wheel_0_site" refsite="wheel_0_axle" gear="0 0 0 0 0 1" kv="5" ctrlrange="-25 25" forcerange="-10 10"/>
    <velocity name="wheel_1" site="wheel_1_site" refsite="wheel_1_axle" gear="0 0 0 0 0 1" kv="5" ctrlrange="-25 25" forcerange="-10 10"/>
    <velocity name="wheel_2" site="wheel_2_site" refsite="wheel_2_axle" gear="0 0 0 0 0 1" kv="5" ctrlrange="-25 25" forcerange="-10 10"/>
  </actuator>
</mujoco>
