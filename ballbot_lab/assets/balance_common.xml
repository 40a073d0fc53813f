<!--
  balance_common.xml - the part shared by the four chapter 5 balancing models (thesis Fig. 5.1,
  a cylinder trunk on a sphere): compiler and solver options, defaults and the floor. It is
  included by balance_planar.xml, balance_sphere_rollers.xml, balance_aniso_capsules.xml and
  balance_ideal_omni.xml; every number is explained in docs/balance_model.md.

  No geom collides through contype/conaffinity (both 0 by default below): every contact the
  models have is an explicit <pair> in the including file, with its own friction and condim.
-->
<mujoco>
  <compiler angle="radian" autolimits="true" inertiafromgeom="true"/>

  <!-- 200 Hz, the thesis' chapter 5 simulator rate. Elliptic cones: the anisotropic capsule
       friction (0.02 across, 1.0 along the rolling direction) is a true ellipse instead of a
       four-edge pyramid, and impratio 10 makes the frictional rows stiff so the driven
       direction does not creep. -->
  <option timestep="0.005" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <default>
    <geom contype="0" conaffinity="0" rgba="0.92 0.92 0.95 1"/>
    <joint armature="0" damping="0"/>
    <default class="wheel">
      <geom rgba="0.2 0.2 0.2 1"/>
    </default>
    <default class="visual">
      <geom group="1" mass="0"/>
    </default>
    <!-- The trunk and the ball, shared by construction: every model writes
         <geom name="trunk_geom" class="trunk"/> and <geom name="ball_geom" class="ball"/>.
         Trunk frame origin = ball centre (upright), so the cylinder (1.0 m, r 0.17 m) spans
         z 0.17 .. 1.17 above the ball centre, just above the wheels' tops (0.16 + 0.045 +
         capsule caps, at most 0.1685). 26.3 kg + ball 2.5 + wheels 3 x 0.4 = 30.0 kg. -->
    <default class="trunk">
      <geom type="cylinder" size="0.17 0.5" pos="0 0 0.67" mass="26.3"/>
    </default>
    <default class="ball">
      <geom type="sphere" size="0.115" mass="2.5" rgba="0.3 0.3 0.35 1"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" rgba="0.6 0.65 0.7 1"/>
  </worldbody>

  <!-- Contacts every model has: the ball rolls on the floor (condim 4: torsional friction
       0.01 m, a rubber ball's ~1.5 cm contact patch, so a ball spun about z relative to the
       trunk turns the trunk instead of spinning in place); the trunk lands on the floor after
       a fall. -->
  <contact>
    <pair name="ball_floor" geom1="floor" geom2="ball_geom" condim="4" friction="1 1 0.01 0.0001 0.0001"/>
    <pair name="trunk_floor" geom1="floor" geom2="trunk_geom" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
  </contact>
</mujoco>
