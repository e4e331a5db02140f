<!--
  handbus hand-over rig (second paper, section 5 and Fig. 7): the reference rig
  (reference_rig.xml: gripper, F/T fingertips, tactile pads, ball-screw table, object; every
  body, joint, constant and setting of it unchanged, see that file for their derivation) plus
  a receiving hand, the person the robot hands the object over to.

  The receiver is a world-side actor, not a CAN node: firmware_sim/world/receiver_hand.py
  drives its three joints through the World's public API from a pre-step hook (the approach,
  a scripted human grasp-force profile and the arm's load force). The robot's controllers see
  it only through the object: the weight their F/T boards feel changes as it takes the load.

  Receiver (world frame: the robot's fingers close along x, so the receiver pinches the
  object's y faces, at the height of the object's centre when it hangs in the gripper):
  - `receiver_z`: vertical slide of the hand (the person's arm), gravity compensated; the
    receiver module makes it a spring-damper around where it starts (the arm's stiffness) plus
    the load force the person applies: a small deliberate lift, then the load its fingers feel.
  - `receiver_a`, `receiver_b`: the thumb and finger, slides along +y and -y, 40 mm from the
    object's faces at 0; `receiver_couple` makes b follow a (one pinch, centred on the hand),
    so the object cannot drift sideways between two force-controlled fingers.
  - pads `receiver_pad_a`/`receiver_pad_b`, 16 x 20 mm (a fingertip), with MuJoCo's own
    contact friction (condim 3, priority 3 over the object, so the pad's friction mu = 0.5 of
    a human fingertip, the second paper's Fig. 3, applies and not the object's), and a softer
    contact than the robot's pads (solref 2 ms: a human fingertip). Why not the Python
    bristle friction of the robot pads (world/friction.py): World binds that model to the pads
    named pad_left/pad_right only, and it was needed because MuJoCo's friction chattered
    between the robot's very stiff fingers while sliding; the receiver's fingers are force
    controlled and soft and it holds the object without sliding (checked:
    tests/sim/test_receiver_hand.py).
  - The receiver's geoms never collide with the robot's pads or the table (pads have contype 0).
  - Kept in step with reference_rig.xml by hand: a change there belongs here too
    (tests/sim/test_receiver_hand.py checks the grasp geometry and joints agree).
  Measured at physics_dt 0.5 ms, 0.2 kg, the receiver alone holding it with its final grip
  (1.4 x m g / (2 x 0.5) = 2.75 N per finger; tests/sim/test_receiver_hand.py): grasp force
  std 3.5e-11 N over 2 s (no chatter), F/N 0.357 (inside mu 0.5), creep of the object down
  the receiver's pads 0.023 mm/s (MuJoCo's soft friction; the robot's bristle pads creep
  below 1e-15 mm/s); approach of 40 mm in 0.78 s, touch peak 0.31 N for a 0.3 N touch force.
-->
<mujoco model="handover_rig">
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
    <!-- receiver pads: MuJoCo contact friction (condim 3), a human fingertip's mu 0.5,
         priority 3 so these parameters, not the object's, make the contact -->
    <default class="receiver_pad">
      <geom type="box" size="0.008 0.001 0.01" contype="0" conaffinity="1" group="0"
            priority="3" condim="3" friction="0.5 0.005 0.0001" solref="0.002 1"
            solimp="0.95 0.99 0.001 0.5 2" rgba="0.85 0.6 0.55 1"/>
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
    <!-- the receiving hand (receiver_hand.py drives it); pinches the object's y faces at the
         height of the object's centre, z = 0.04 -->
    <body name="receiver" pos="0 0 0.04" gravcomp="1">
      <joint name="receiver_z" type="slide" axis="0 0 1" range="-0.03 0.03" damping="2"/>
      <inertial pos="0 0 0" mass="0.3" diaginertia="1e-3 1e-3 1e-3"/>
      <geom type="box" size="0.02 0.005 0.01" pos="0 -0.082 0" rgba="0.9 0.75 0.65 1"/>
      <geom type="box" size="0.02 0.005 0.01" pos="0 0.082 0" rgba="0.9 0.75 0.65 1"/>
      <body name="receiver_finger_a" pos="0 -0.07 0" gravcomp="1">
        <joint name="receiver_a" type="slide" axis="0 1 0" range="-0.005 0.05" damping="0.5"/>
        <inertial pos="0 0 0" mass="0.02" diaginertia="2e-6 2e-6 2e-6"/>
        <geom type="box" size="0.008 0.003 0.01" pos="0 0 0" rgba="0.9 0.75 0.65 1"/>
        <geom name="receiver_pad_a" class="receiver_pad" pos="0 0.004 0"/>
        <site name="receiver_pad_a_surface" pos="0 0.005 0" xyaxes="1 0 0 0 0 1" size="0.002"/>
      </body>
      <body name="receiver_finger_b" pos="0 0.07 0" gravcomp="1">
        <joint name="receiver_b" type="slide" axis="0 -1 0" range="-0.005 0.05" damping="0.5"/>
        <inertial pos="0 0 0" mass="0.02" diaginertia="2e-6 2e-6 2e-6"/>
        <geom type="box" size="0.008 0.003 0.01" pos="0 0 0" rgba="0.9 0.75 0.65 1"/>
        <geom name="receiver_pad_b" class="receiver_pad" pos="0 -0.004 0"/>
        <site name="receiver_pad_b_surface" pos="0 -0.005 0" xyaxes="-1 0 0 0 0 1" size="0.002"/>
      </body>
    </body>
  </worldbody>

  <equality>
    <!-- receiver: one pinch, finger b mirrors finger a -->
    <joint name="receiver_couple" joint1="receiver_b" joint2="receiver_a" polycoef="0 1 0 0 0"
           solref="0.002 1"/>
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
