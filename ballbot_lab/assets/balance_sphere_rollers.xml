<!--
  balance_sphere_rollers.xml - chapter 5 omniwheels modelled with spheres:
  three hubs carrying fixed spherical rollers, plus ball arresters
  (docs/balance_model.md, section sphere_rollers).

  Omniwheels as in thesis Fig. 5.2: a cylindrical hub on a hinge (its axle) with ten evenly
  spaced FIXED spherical rollers on its rim (radius 0.01 m, centres 0.035 m from the axle, so
  the wheel's outer radius is 0.045 m and neighbouring rollers are 1.6 mm apart). Fixed
  rollers cannot roll sideways: the ball must slide across them (isotropic friction 0.5,
  the value that moved the ball best on the upright rig; see the docs).
  Ball arresters (thesis Fig. 5.3): one fixed sphere (radius 0.02 m, no mass of its own) on
  the trunk diametrically opposite each wheel (azimuth + 180 deg), 25 deg BELOW the ball's
  equator, touching the ball in the nominal pose; with the wheels above and the arresters
  below the equator the ball is caged. Low friction (0.1): real arresters are ball-transfer
  units or slippery pads.

  Wheel k (k = 0, 1, 2) sits at azimuth 120 k deg and touches the ball 45 deg from its top; its
  centre is 0.16 m (= ball radius 0.115 + wheel radius 0.045) from the ball centre along the
  contact direction n_k. Wheel frame (xyaxes): x = -n_k (towards the ball centre), z = the
  axle u_k = -e_theta_k (in the meridian plane, pointing up and in), y = z cross x.
  Sign convention: positive wheel speed = right-handed about u_k; the rim at the contact then
  moves clockwise seen from above (-e_phi_k) and drags the ball surface with it, so +1 rad/s on
  all three wheels spins the ball about -z relative to the trunk and the trunk yaws +z.
-->
<mujoco model="balance_sphere_rollers">
  <include file="balance_common.xml"/>

  <worldbody>
    <body name="ball" pos="0 0 0.115">
      <freejoint name="ball_root"/>
      <geom name="ball_geom" class="ball"/>
    </body>

    <body name="trunk" pos="0 0 0.115">
      <freejoint name="trunk_root"/>
      <geom name="trunk_geom" class="trunk"/>

      <body name="wheel_0" pos="0.113137 0 0.113137" xyaxes="-0.707107 0 -0.707107 0 -1 0">
        <joint name="wheel_0_joint" type="hinge" axis="0 0 1" armature="0.005"/>
        <geom name="wheel_0_hub" class="wheel" type="cylinder" size="0.028 0.008" mass="0.2"/>
        <geom name="wheel_0_roller_0" class="wheel" type="sphere" size="0.01" pos="0.035000 0.000000 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_0_roller_1" class="wheel" type="sphere" size="0.01" pos="0.028316 0.020572 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_0_roller_2" class="wheel" type="sphere" size="0.01" pos="0.010816 0.033287 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_0_roller_3" class="wheel" type="sphere" size="0.01" pos="-0.010816 0.033287 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_0_roller_4" class="wheel" type="sphere" size="0.01" pos="-0.028316 0.020572 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_0_roller_5" class="wheel" type="sphere" size="0.01" pos="-0.035000 0.000000 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_0_roller_6" class="wheel" type="sphere" size="0.01" pos="-0.028316 -0.020572 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_0_roller_7" class="wheel" type="sphere" size="0.01" pos="-0.010816 -0.033287 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_0_roller_8" class="wheel" type="sphere" size="0.01" pos="0.010816 -0.033287 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_0_roller_9" class="wheel" type="sphere" size="0.01" pos="0.028316 -0.020572 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
      </body>

      <body name="wheel_1" pos="-0.056569 0.097980 0.113137" xyaxes="0.353553 -0.612372 -0.707107 0.866025 0.5 0">
        <joint name="wheel_1_joint" type="hinge" axis="0 0 1" armature="0.005"/>
        <geom name="wheel_1_hub" class="wheel" type="cylinder" size="0.028 0.008" mass="0.2"/>
        <geom name="wheel_1_roller_0" class="wheel" type="sphere" size="0.01" pos="0.035000 0.000000 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_1_roller_1" class="wheel" type="sphere" size="0.01" pos="0.028316 0.020572 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_1_roller_2" class="wheel" type="sphere" size="0.01" pos="0.010816 0.033287 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_1_roller_3" class="wheel" type="sphere" size="0.01" pos="-0.010816 0.033287 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_1_roller_4" class="wheel" type="sphere" size="0.01" pos="-0.028316 0.020572 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_1_roller_5" class="wheel" type="sphere" size="0.01" pos="-0.035000 0.000000 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_1_roller_6" class="wheel" type="sphere" size="0.01" pos="-0.028316 -0.020572 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_1_roller_7" class="wheel" type="sphere" size="0.01" pos="-0.010816 -0.033287 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_1_roller_8" class="wheel" type="sphere" size="0.01" pos="0.010816 -0.033287 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_1_roller_9" class="wheel" type="sphere" size="0.01" pos="0.028316 -0.020572 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
      </body>

      <body name="wheel_2" pos="-0.056569 -0.097980 0.113137" xyaxes="0.353553 0.612372 -0.707107 -0.866025 0.5 0">
        <joint name="wheel_2_joint" type="hinge" axis="0 0 1" armature="0.005"/>
        <geom name="wheel_2_hub" class="wheel" type="cylinder" size="0.028 0.008" mass="0.2"/>
        <geom name="wheel_2_roller_0" class="wheel" type="sphere" size="0.01" pos="0.035000 0.000000 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_2_roller_1" class="wheel" type="sphere" size="0.01" pos="0.028316 0.020572 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_2_roller_2" class="wheel" type="sphere" size="0.01" pos="0.010816 0.033287 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_2_roller_3" class="wheel" type="sphere" size="0.01" pos="-0.010816 0.033287 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_2_roller_4" class="wheel" type="sphere" size="0.01" pos="-0.028316 0.020572 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_2_roller_5" class="wheel" type="sphere" size="0.01" pos="-0.035000 0.000000 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_2_roller_6" class="wheel" type="sphere" size="0.01" pos="-0.028316 -0.020572 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_2_roller_7" class="wheel" type="sphere" size="0.01" pos="-0.010816 -0.033287 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_2_roller_8" class="wheel" type="sphere" size="0.01" pos="0.010816 -0.033287 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
        <geom name="wheel_2_roller_9" class="wheel" type="sphere" size="0.01" pos="0.028316 -0.020572 0" mass="0.02" rgba="0.8 0.3 0.1 1"/>
      </body>

      <!-- ball arresters: azimuth 180, 300, 60 deg, 25 deg below the equator, 0.135 m from the ball centre -->
      <geom name="arrester_0" type="sphere" size="0.02" pos="-0.122352 0 -0.057053" mass="0" rgba="0.1 0.5 0.8 1"/>
      <geom name="arrester_1" type="sphere" size="0.02" pos="0.061176 -0.105960 -0.057053" mass="0" rgba="0.1 0.5 0.8 1"/>
      <geom name="arrester_2" type="sphere" size="0.02" pos="0.061176 0.105960 -0.057053" mass="0" rgba="0.1 0.5 0.8 1"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="wheel_0_roller_0" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_0_roller_1" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_0_roller_2" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_0_roller_3" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_0_roller_4" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_0_roller_5" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_0_roller_6" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_0_roller_7" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_0_roller_8" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_0_roller_9" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_1_roller_0" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_1_roller_1" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_1_roller_2" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_1_roller_3" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_1_roller_4" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_1_roller_5" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_1_roller_6" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_1_roller_7" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_1_roller_8" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_1_roller_9" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_2_roller_0" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_2_roller_1" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_2_roller_2" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_2_roller_3" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_2_roller_4" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_2_roller_5" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_2_roller_6" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_2_roller_7" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_2_roller_8" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair geom1="wheel_2_roller_9" geom2="ball_geom" condim="3" friction="0.5 0.5 0.005 0.0001 0.0001"/>
    <pair name="arrester_0_ball" geom1="arrester_0" geom2="ball_geom" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"/>
    <pair name="arrester_1_ball" geom1="arrester_1" geom2="ball_geom" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"/>
    <pair name="arrester_2_ball" geom1="arrester_2" geom2="ball_geom" condim="3" friction="0.1 0.1 0.005 0.0001 0.0001"/>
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
    <velocity name="wheel_0" joint="wheel_0_joint" kv="5" ctrlrange="-25 25" forcerange="-10 10"/>
    <velocity name="wheel_1" joint="wheel_1_joint" kv="5" ctrlrange="-25 25" forcerange="-10 10"/>
    <velocity name="wheel_2" joint="wheel_2_joint" kv="5" ctrlrange="-25 25" forcerange="-10 10"/>
  </actuator>
</mujoco>
