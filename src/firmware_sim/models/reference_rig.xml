<!--
  handbus reference rig (first paper, Fig. 6/7; plant of the second paper, eq. 7).

  Two parallel fingers driven by one DC motor through a harmonic drive (N = 50) and a
  rack-and-pinion (pinion radius r = 10 mm): each finger moves k2 = r/N = 2.0e-4 m per motor
  radian, closing toward the object. An F/T sensor sits between each finger carriage and its
  fingertip; the fingertip carries a 30 x 27 mm tactile pad. The object (box, 50 x 50 x 80 mm,
  0.2 kg, mu 0.4 by default) stands on a ball-screw table that moves on the vertical slide
  `table_z`. Read docs/rig_model.md for the full derivation; firmware_sim.world.World reads
  every number it needs from this file (custom numerics below), nothing is hard-coded there.

  Parameters and where they come from
  - Motor: hinge `motor`, J_eff = 1.000e-5 kg m^2 (chosen: rotor + harmonic-drive wave generator
    of a ~20 W DC motor; armature 9.9946e-6 + rotor body 1e-9 + reflected finger masses
    2 * 0.055 kg * k2^2 = 4.4e-9). Damping B = 119.2 * J_eff = 1.192e-3 N m s/rad (eq. 7: the
    amplifier's PI over J w' = tau - B w gives (B+Kp)/J = 218.36, Kp/J = 99.16, so B/J = 119.2;
    physically back-EMF damping Kt^2/R, e.g. Kt = 23 mN m/A, R = 0.45 ohm).
  - Coupling: equality/joint finger = k2 * motor for both fingers (polycoef). Rigid in intent;
    with diagexact the measured coupling error is 2.4e-9 m at 3.7 N (0.03 % of the finger
    spring deflection). Without diagexact the compile-time diagonal of this row is 1/J = 1e5
    instead of the true ~18 1/kg and the coupling error was 3.7e-5 m (four times the spring
    deflection): diagexact is required.
  - Rated torque 8.0 mN m gives 20 N per finger (tau = 2 k2 F, ideal transmission).
  - Finger stiffness: slide joint `tip_left`/`tip_right` between carriage and fingertip,
    stiffness 4.04e5 N/m, damping 20 N s/m. Kx = k_tip * k2 = 80.8 N/rad for the spring alone;
    in series with the (stiff) contact the measured grasp-force slope is Kx = 80.0 N/rad
    (second paper: Kx = 80 N/rad). The spring joint was chosen over contact softness: a
    contact-only compliance of the same stiffness works but scales with the number of contact
    points the collider makes (object-shape dependent) and creeps 4.6x more.
  - Fingertip below the F/T sensor: 5 g. Its weight (0.049 N along sensor +x) is removed by
    World.ft_wrench (raw=True keeps it).

  Integrator and contact settings (measured at physics_dt = 0.5 ms; see docs/rig_model.md)
  - integrator="discrete": the 4.04e5 N/m spring on a 5 g fingertip has w = 9e3 rad/s,
    w h = 4.5; implicitfast (explicit joint stiffness) diverges within 8 ms unless the tip gets
    >= ~0.03 kg of fake armature. discrete folds joint stiffness into the solver metric and is
    stable with the light tip.
  - cone="elliptic", impratio="30": isotropic Coulomb cone, friction rows 30x harder than the
    normal row to suppress the regularised model's slow slip.
  - noslip_iterations="0": NoSlip (2 iterations) removed creep entirely but locked in
    spurious tangential forces (0.49 N along sensor y, 6 % left/right Fx asymmetry); without it
    the creep is already 100x below the bound.
  - diagexact enabled (see coupling).
  - object geom priority=1 governs all its contacts: condim=3 (point contact with friction,
    as in the paper; the 4-point face contact resists torsion), friction = object mu,
    solref="0.0006 1", solimp="0.99 0.99 0.001 0.5 2" (constant impedance: linear contact
    stiffness, about 3e7 N/m per pad, about 1 % of the finger compliance).
  Measured: creep at 1.5x the minimum grasp force over 5 s: 0.0006 mm/s (0.2 kg, mu 0.4),
  0.0009 mm/s (0.35 kg, mu 0.5); bound 0.05 mm/s. Effective friction f/F at slip onset:
  0.400 / 0.500 (error < 0.1 %); bound 5 %.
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
