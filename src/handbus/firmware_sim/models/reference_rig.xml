<!--
  handbus reference rig (first paper, Fig. 6/7; plant of the second paper, eq. 7).

  Two parallel fingers driven by one DC motor through a harmonic drive (N = 50) and a
  rack-and-pinion (pinion radius r = 10 mm): each finger moves k2 = r/N = 2.0e-4 m per motor
  radian, closing toward the object. An F/T sensor sits between each finger carriage and its
  fingertip; the fingertip carries a 30 x 27 mm tactile pad. The object (box 50 x 50 x 80 mm,
  0.2 kg, mu 0.4 by default) stands on a ball-screw table on the vertical slide `table_z`.
  firmware_sim.world.World reads every constant it needs from this file (custom numerics
  below). Full derivation and measurements: docs/rig_model.md.

  Parameters (source)
  - Motor hinge `motor`: J = 1.000e-5 kg m^2 (chosen: rotor + harmonic-drive wave generator of
    a ~20 W DC motor; armature 9.9946e-6 + rotor body 1e-9 + reflected finger masses
    2 x 0.055 kg x k2^2 = 4.4e-9). Damping B = 119.2 J = 1.192e-3 N m s/rad (eq. 7: a PI
    velocity loop over J w' = tau - B w gives Kp/J = 99.16, (B+Kp)/J = 218.36; physically the
    back-EMF damping Kt^2/R, e.g. Kt = 23 mN m/A, R = 0.45 ohm).
  - Coupling: equality/joint finger = k2 * motor for both fingers (polycoef), diagexact on.
    Measured coupling error 1.3e-8 m at 20 N (0.03 % of the finger spring travel). Without
    diagexact the compile-time diagonal of this row is 1/J = 1e5 instead of ~18 1/kg and the
    error was 3.7e-5 m, four times the spring travel.
  - Rated torque 8.0 mN m = 2 k2 x 20 N (second paper: 20 N at the fingers).
  - Finger stiffness: spring joints `tip_left`/`tip_right` between carriage and fingertip,
    4.05e5 N/m, 20 N s/m. With the stiff pad contact in series the grasp force rises by
    Kx = 80.0 N per motor radian (measured 79.98 at 0.2 kg, 80.09 at 0.35 kg; second paper:
    80 N/rad). Chosen over contact softness, which makes Kx depend on the number of contact
    points and on the object mass (+16 % from 0.2 to 0.35 kg) and creeps 4.6x more.
  - Fingertip below the F/T sensor: 5 g; its weight (0.049 N on sensor +x) is removed by
    World.ft_wrench (raw=True keeps it).

  Settings and why (measured at physics_dt = 0.5 ms)
  - integrator="discrete": the 4.05e5 N/m spring on a 5 g fingertip has w h = 4.5;
    implicitfast (explicit stiffness) diverged within 8 ms unless the tip got >= 0.03 kg of
    fake armature. discrete folds joint stiffness into the solver metric.
  - Pad contacts are frictionless here (pad class: condim 1, priority 2, solref 0.0006,
    solimp 0.99 constant, ~3e7 N/m per pad): their Coulomb friction is an elasto-plastic
    bristle model in firmware_sim/world/friction.py (pad shear 2e4 N/m, limit exactly mu N).
    Reason: with MuJoCo friction on these contacts (elliptic cone, impratio 30, object
    solref 0.0006 / solimp 0.99) creep (0.0007 mm/s) and mu at slip onset (0.400) were fine,
    but sliding makes normal motion in MuJoCo's convex model, which emptied the contact's
    0.04 um penetration: the grasp force chattered 0 <-> 2x (std 100 %, 40 % of the steps
    without contact) and the object slid at 0.4 instead of 1.0 m/s^2. solreffriction
    "0 -3" with impratio 1e5 kept creep at 0.0004 mm/s but still chattered from 0.8 x the
    minimum force down; NoSlip (2 iterations) stopped creep but locked in 0.49 N of spurious
    tangential force (6 % left/right asymmetry of Fx).
  - cone="elliptic", impratio="30", noslip_iterations="0": for the object-table contact
    (object geom, priority 1, condim 3, friction = object mu).
  Measured with the final model: creep at 1.5x the minimum grasp force over 5 s: 0 (below
  1e-15 mm/s; bound 0.05 mm/s); f/F at slip onset: 0.40008 (mu 0.4), 0.50010 (0.5), 0.47009
  (0.47): +0.02 %; bound 5 %. Sliding at 0.8 x the minimum force: acceleration within 0.2 %
  of g (1 - 0.8), grasp force std 0.1 %.
-->
<mujoco model="reference_rig">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.0005" integrator="discrete" cone="elliptic" impratio="30"
          noslip_iterations="0" solver="Newton" iterations="50" tolerance="1e-10"
          gravity="0 0 -9.81">
    <flag diagexact="enable"/>
  </option>

  <custom>
    <!-- read by firmware_sim.world.World.grasp_geometry(); k2 = pinion radius / gear ratio
         must equal the polycoef of the coupling equalities (checked at load) -->
    <numeric name="handbus_gear_ratio" data="50"/>
    <numeric name="handbus_pinion_radius" data="0.01"/>
    <numeric name="handbus_rated_torque" data="0.008"/>
    <numeric name="handbus_rated_grasp_force" data="20"/>
    <numeric name="handbus_kx" data="80"/>
  </custom>

  <default>
    <!-- everything is visual unless it says otherwise -->
    <geom contype="0" conaffinity="0" density="0" group="1"/>
    <!-- pads: frictionless MuJoCo contacts (condim 1, priority over the object); the
         Coulomb friction of pad and object is added by firmware_sim.world.friction -->
    <default class="pad">
      <geom type="box" size="0.015 0.0135 0.001" contype="0" conaffinity="1" group="0"
            priority="2" condim="1" solref="0.0006 1" solimp="0.99 0.99 0.001 0.5 2"
            rgba="0.2 0.2 0.25 1"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 -0.4 0.5" dir="0 1 -1"/>
    <geom name="floor" type="plane" size="0.4 0.4 0.01" pos="0 0 -0.4" contype="0" conaffinity="1"
          group="0" rgba="0.8 0.8 0.8 1"/>

    <!-- ball-screw table: the top face is at z = 0 when table_z = 0 -->
    <body name="table" pos="0 0 0" gravcomp="1">
      <joint name="table_z" type="slide" axis="0 0 1" range="-0.3 0.05"/>
      <inertial pos="0 0 -0.01" mass="1.0" diaginertia="1.2e-3 1.2e-3 2.4e-3"/>
      <geom name="table_top" type="box" size="0.06 0.06 0.01" pos="0 0 -0.01" contype="0"
            conaffinity="1" group="0" rgba="0.55 0.45 0.35 1"/>
      <geom type="cylinder" size="0.006 0.15" pos="0 0.05 -0.17" rgba="0.6 0.6 0.6 1"/>
    </body>

    <!-- the grasped object; mass, inertia, size and friction are overridden by World -->
    <body name="object" pos="0 0 0.04">
      <freejoint name="object"/>
      <inertial pos="0 0 0" mass="0.2" diaginertia="1.4833e-4 1.4833e-4 8.3333e-5"/>
      <geom name="object" type="box" size="0.025 0.025 0.04" contype="1" conaffinity="1" group="0"
            priority="1" condim="3" friction="0.4 0.005 0.0001" solref="0.0006 1"
            solimp="0.99 0.99 0.001 0.5 2" rgba="0.85 0.5 0.2 1"/>
    </body>

    <!-- gripper base, fixed in the world; finger axis is world x, pads centred at z = 0.04 -->
    <body name="gripper" pos="0 0 0.04">
      <geom type="box" size="0.065 0.02 0.008" pos="0 0 0.045" rgba="0.3 0.3 0.35 1"/>

      <body name="motor" pos="0 0 0.06">
        <joint name="motor" type="hinge" axis="0 1 0" armature="9.9946e-6" damping="1.192e-3"/>
        <inertial pos="0 0 0" mass="0.01" diaginertia="1e-9 1e-9 1e-9"/>
        <geom type="cylinder" size="0.012 0.02" pos="0 -0.02 0" euler="1.5708 0 0" rgba="0.1 0.1 0.1 1"/>
        <geom type="box" size="0.011 0.002 0.002" pos="0 0.001 0" rgba="0.9 0.9 0.2 1"/>
      </body>

      <!-- left finger: carriage on the rack, slides +x (closing); the F/T sensor is the
           interface between carriage and fingertip (site ft_left, at the tip body origin) -->
      <body name="finger_left" pos="-0.05 0 0">
        <joint name="finger_left" type="slide" axis="1 0 0" range="-0.002 0.02"/>
        <inertial pos="0 0 0.02" mass="0.05" diaginertia="2e-5 2e-5 5e-6"/>
        <geom type="box" size="0.006 0.012 0.03" pos="0 0 0.02" rgba="0.4 0.4 0.45 1"/>
        <body name="tip_left" pos="0.012 0 0">
          <joint name="tip_left" type="slide" axis="1 0 0" stiffness="4.05e5" damping="20"/>
          <inertial pos="0.004 0 0" mass="0.005" diaginertia="1e-7 1e-7 1e-7"/>
          <!-- sensor frame: z from the object into the fingertip (-x world), x down (-z world) -->
          <site name="ft_left" pos="0 0 0" xyaxes="0 0 -1 0 -1 0" size="0.004"/>
          <geom type="cylinder" size="0.01 0.003" pos="0.003 0 0" euler="0 1.5708 0" rgba="0.7 0.7 0.75 1"/>
          <geom name="pad_left" class="pad" pos="0.007 0 0" xyaxes="0 1 0 0 0 1"/>
          <!-- pad frame: origin at the centre of the contact face, z out of the pad toward the
               object, y up (taxel rows), x = y cross z (taxel columns) -->
          <site name="pad_left_surface" pos="0.008 0 0" xyaxes="0 1 0 0 0 1" size="0.002"/>
        </body>
      </body>

      <body name="finger_right" pos="0.05 0 0">
        <joint name="finger_right" type="slide" axis="-1 0 0" range="-0.002 0.02"/>
        <inertial pos="0 0 0.02" mass="0.05" diaginertia="2e-5 2e-5 5e-6"/>
        <geom type="box" size="0.006 0.012 0.03" pos="0 0 0.02" rgba="0.4 0.4 0.45 1"/>
        <body name="tip_right" pos="-0.012 0 0">
          <joint name="tip_right" type="slide" axis="-1 0 0" stiffness="4.05e5" damping="20"/>
          <inertial pos="-0.004 0 0" mass="0.005" diaginertia="1e-7 1e-7 1e-7"/>
          <site name="ft_right" pos="0 0 0" xyaxes="0 0 -1 0 1 0" size="0.004"/>
          <geom type="cylinder" size="0.01 0.003" pos="-0.003 0 0" euler="0 1.5708 0" rgba="0.7 0.7 0.75 1"/>
          <geom name="pad_right" class="pad" pos="-0.007 0 0" xyaxes="0 -1 0 0 0 1"/>
          <site name="pad_right_surface" pos="-0.008 0 0" xyaxes="0 -1 0 0 0 1" size="0.002"/>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <!-- rack-and-pinion + harmonic drive: finger (m) = k2 * motor (rad), k2 = 0.01 / 50 -->
    <joint name="couple_left" joint1="finger_left" joint2="motor" polycoef="0 2e-4 0 0 0"
           solref="0.0001 1" solimp="0.9999 0.9999 0.001 0.5 2"/>
    <joint name="couple_right" joint1="finger_right" joint2="motor" polycoef="0 2e-4 0 0 0"
           solref="0.0001 1" solimp="0.9999 0.9999 0.001 0.5 2"/>
  </equality>

  <actuator>
    <!-- motor torque, written by World.set_joint_torque("motor", tau) (amplifier firmware) -->
    <motor name="motor" joint="motor" gear="1"/>
    <!-- ball-screw table servo: kp (pos - q) + kv (vel - qdot) + ff; World.set_table_target -->
    <pid name="table" joint="table_z" kp="1e6" kv="2000" input="pos vel ff"/>
  </actuator>

  <sensor>
    <force name="ft_left_force" site="ft_left"/>
    <torque name="ft_left_torque" site="ft_left"/>
    <force name="ft_right_force" site="ft_right"/>
    <torque name="ft_right_torque" site="ft_right"/>
  </sensor>
</mujoco>
