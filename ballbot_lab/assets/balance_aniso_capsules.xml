<!--
  balance_aniso_capsules.xml - chapter 5 omniwheels modelled as capsules with
  anisotropic friction
  (docs/balance_model.md, section aniso_capsules).

  Omniwheels as capsules with anisotropic friction (the thesis' [49], Salehi et al.): each wheel
  is one capsule (radius 0.045 m, half-length 0.012 m) whose axis is the wheel axle, on a hinge
  about that axis. One <pair> per wheel: friction 0.02 along the first contact tangent (the
  capsule axis = the passive roller direction), 1.0 along the second (the rolling direction).
  Stock MuJoCo orients a sphere-capsule contact frame by world axes, not by the capsule axis:
  ballbot_lab.balance.aniso.install() (loaded by ballbot_lab.balance.model) makes the first
  tangent the capsule axis. Without it the anisotropy points the wrong way.

  Wheel k (k = 0, 1, 2) sits at azimuth 120 k deg and touches the ball 45 deg from its top; its
  centre is 0.16 m (= ball radius 0.115 + wheel radius 0.045) from the ball centre along the
  contact direction n_k. Wheel frame (xyaxes): x = -n_k (towards the ball centre), z = the
  axle u_k = -e_theta_k (in the meridian plane, pointing up and in), y = z cross x.
  Sign convention: positive wheel speed = right-handed about u_k; the rim at the contact then
  moves clockwise seen from above (-e_phi_k) and drags the ball surface with it, so +1 rad/s on
  all three wheels spins the ball about -z relative to the trunk and the trunk yaws +z.
-->
<mujoco model="balance_aniso_capsules">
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
        <geom name="wheel_0_geom" class="wheel" type="capsule" size="0.045 0.012" mass="0.4"/>
      </body>

      <body name="wheel_1" pos="-0.056569 0.097980 0.113137" xyaxes="0.353553 -0.612372 -0.707107 0.866025 0.5 0">
        <joint name="wheel_1_joint" type="hinge" axis="0 0 1" armature="0.005"/>
        <geom name="wheel_1_geom" class="wheel" type="capsule" size="0.045 0.012" mass="0.4"/>
      </body>

      <body name="wheel_2" pos="-0.056569 -0.097980 0.113137" xyaxes="0.353553 0.612372 -0.707107 -0.866025 0.5 0">
        <joint name="wheel_2_joint" type="hinge" axis="0 0 1" armature="0.005"/>
        <geom name="wheel_2_geom" class="wheel" type="capsule" size="0.045 0.012" mass="0.4"/>
      </body>
    </body>
  </worldbody>

  <!-- friction[0] (first tangent = capsule axis after aniso.install()) low: passive rollers;
       friction[1] (rolling direction) high: traction. condim 3: no torsional term. -->
  <contact>
    <pair name="wheel_0_ball" geom1="wheel_0_geom" geom2="ball_geom" condim="3" friction="0.02 1.0 0.005 0.0001 0.0001"/>
    <pair name="wheel_1_ball" geom1="wheel_1_geom" geom2="ball_geom" condim="3" friction="0.02 1.0 0.005 0.0001 0.0001"/>
    <pair name="wheel_2_ball" geom1="wheel_2_geom" geom2="ball_geom" condim="3" friction="0.02 1.0 0.005 0.0001 0.0001"/>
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
