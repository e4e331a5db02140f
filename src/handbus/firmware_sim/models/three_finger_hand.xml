<!--
  handbus three-finger hand (third paper, "Adaptive Grasping by Multi Fingered Hand with
  Tactile Sensor based on Robust Force and Position Control", Table I, Figs. 7-8).

  Three fingers x four joints (abduction, then three flexions about one lateral axis), twelve
  joints each driven by a DC motor through a gear and a CiA 402 servo amp in cyclic synchronous
  torque (the paper: current reference to the servo amplifier); four 6-axis F/T sensors (three
  fingertips + the wrist); a 86-taxel tactile pad (3 mm pitch) on each fingertip. The hand hangs
  from an arm on a vertical slide (the paper's manipulator lifts the object); a 52 g cylinder
  stands on a fixed table between the fingers; a wall (a plate, mocap body) can be placed for
  the pushing-wall experiment. firmware_sim.world.hand_world.HandWorld reads every constant it
  needs from this file. Full derivation and measurements: docs/rig_model.md "three-finger rig".

  Kinematics = controllers.laws.paper3_kinematics.FingerKinematics (the assumed finger): in a
  finger's base frame (site <finger>_base) the finger points along +x at q = 0, the abduction
  joint turns about base z, the flexions about the (abducted) base y, positive flexion curls the
  finger toward base -z (toward the palm centre); phalanges 65 / 55 / 42 mm (Table I: finger
  length 162 mm). The fingertip point (end of the distal phalanx) is the centre of the pad face.
  Finger bases on a 50 mm circle 10 mm below the palm: thumb at azimuth 180 deg, index +35,
  middle -35; at q = 0 the fingers hang straight down and their pads face the palm axis.

  Drive train (Table I): gear ratios 1/118 (abduction), 1/188 (flexion 1), 1/100 (flexion 2),
  1/94 (flexion 3); motors with 8.7 mN m (large) and 5.6 mN m (small) starting torque: large
  on flexion 1 of every finger and flexion 2 of the thumb (the thumb gives 4.0 N, the others
  2.0 N), small elsewhere. Rotor inertia (chosen, rotor + first gear stage): 2.0e-7 / 1.2e-7
  kg m^2, reflected to the joint as armature J_m N^2. Back-EMF damping Kt^2/R (chosen: Kt 5.0 /
  4.0 mN m/A, R 7 / 8 ohm) reflected as joint damping B_m N^2; the amp's current loop cancels it
  (servo_amp.py). Gear friction: frictionloss 0.08 N m on every joint (Table I: back
  drivability of the planetary gear 0.08 N m). Backlash (0.6 deg) is not modelled.
  Per joint, custom numeric handbus_<joint> = (gear ratio, rotor inertia kg m^2, back-EMF
  damping N m s/rad at the motor, starting torque N m, torque constant N m/A).
  Encoders: 16000 increments per motor revolution (Table I), custom handbus_encoder_increments.

  Fingertip (Fig. 8b): the F/T sensor sits between the distal phalanx and the pad carrier; the
  carrier rides on the viscoelastic layer, a slide joint <finger>_tip along the pad normal,
  2000 N/m and 5 N s/m (chosen soft: 1 mm per 2 N; the sampled DOB + force loop at the
  bus-limited 9 ms period is stable up to about 4e3 N/m, docs/rig_model.md). Sensor frame
  (site ft_<finger>) = the distal phalanx frame: z from the object into the fingertip (a push
  reads Fz > 0), x along the phalanx toward the tip. Pad frame (site pad_<finger>_surface):
  origin at the centre of the contact face, z out of the pad toward the object, y toward the
  finger base (taxel row 0), x = y cross z (taxel columns), as on the reference rig.

  Pad face: flat here (a 30 x 27 mm box). On the cylinder it makes a line contact that is never
  exactly parallel: MuJoCo puts it at the two ends of the pad, their split (the centre of
  pressure) set by micro-radians of tilt and jumping by millimetres from frame to frame with no
  slip; HandWorld therefore images a flat pad as its layer's pressure under the object (a
  Winkler layer, tipped by the friction through the layer's thickness), not by that split.
  HandWorld's world option pad_face="dome" makes each pad a 20 mm sphere with its apex at
  the pad face centre instead (one contact point in the pad's interior; sphere-cylinder and
  sphere-box are exact colliders) and projects the layer's patch and shear onto the taxels.

  Contacts: pads are frictionless MuJoCo contacts (condim 1, priority 2) and their Coulomb
  friction with the object is firmware_sim.world.friction's bristle model, as on the reference
  rig; the pad-wall contact is frictionless (the wall is pushed along its normal). The object
  (cylinder, or a cube: HandWorld object_shape) has MuJoCo friction with the table.
-->
<mujoco model="three_finger_hand">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.0005" integrator="implicitfast" cone="elliptic" impratio="30"
          noslip_iterations="0" solver="Newton" iterations="50" tolerance="1e-10"
          gravity="0 0 -9.81"/>

  <custom>
    <numeric name="handbus_encoder_increments" data="16000"/>
    <numeric name="handbus_thumb_abd" data="118 1.2e-07 2e-06 0.0056 0.004"/>
    <numeric name="handbus_thumb_flex1" data="188 2e-07 3.57143e-06 0.0087 0.005"/>
    <numeric name="handbus_thumb_flex2" data="100 2e-07 3.57143e-06 0.0087 0.005"/>
    <numeric name="handbus_thumb_flex3" data="94 1.2e-07 2e-06 0.0056 0.004"/>
    <numeric name="handbus_index_abd" data="118 1.2e-07 2e-06 0.0056 0.004"/>
    <numeric name="handbus_index_flex1" data="188 2e-07 3.57143e-06 0.0087 0.005"/>
    <numeric name="handbus_index_flex2" data="100 1.2e-07 2e-06 0.0056 0.004"/>
    <numeric name="handbus_index_flex3" data="94 1.2e-07 2e-06 0.0056 0.004"/>
    <numeric name="handbus_middle_abd" data="118 1.2e-07 2e-06 0.0056 0.004"/>
    <numeric name="handbus_middle_flex1" data="188 2e-07 3.57143e-06 0.0087 0.005"/>
    <numeric name="handbus_middle_flex2" data="100 1.2e-07 2e-06 0.0056 0.004"/>
    <numeric name="handbus_middle_flex3" data="94 1.2e-07 2e-06 0.0056 0.004"/>
  </custom>

  <default>
    <geom contype="0" conaffinity="0" density="0" group="1"/>
    <default class="pad">
      <geom type="box" size="0.015 0.0135 0.001" contype="0" conaffinity="1" group="0"
            priority="2" condim="1" solref="0.0006 1" solimp="0.99 0.99 0.001 0.5 2"
            rgba="0.2 0.2 0.25 1"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 -0.4 0.6" dir="0 1 -1"/>
    <geom name="floor" type="plane" size="0.6 0.6 0.01" pos="0 0 -0.4" contype="0" conaffinity="1"
          group="0" rgba="0.8 0.8 0.8 1"/>

    <!-- fixed table: top face at z = 0 -->
    <body name="table" pos="0 0 0">
      <geom name="table_top" type="box" size="0.15 0.15 0.01" pos="0 0 -0.01" contype="0"
            conaffinity="1" group="0" rgba="0.55 0.45 0.35 1"/>
    </body>

    <!-- the grasped object: a 52 g cylinder (paper wrapped, 50 mm x 100 mm) by default;
         shape, mass and friction are set by HandWorld -->
    <body name="object" pos="0 0 0.05">
      <freejoint name="object"/>
      <inertial pos="0 0 0" mass="0.052" diaginertia="5.146e-5 5.146e-5 1.625e-5"/>
      <geom name="object" type="cylinder" size="0.025 0.05" contype="1" conaffinity="1" group="0"
            priority="1" condim="3" friction="0.5 0.005 0.0001" solref="0.0006 1"
            solimp="0.99 0.99 0.001 0.5 2" rgba="0.9 0.9 0.85 1"/>
    </body>

    <!-- the wall of the pushing-wall experiment: a 4 mm metal plate, 30 x 30 mm (no larger than
         a pad, so that next to the thumb it cannot reach the other fingers), normal along its
         x; parked out of reach until HandWorld.place_wall puts it somewhere -->
    <body name="wall" mocap="true" pos="0.5 0.5 0.3">
      <geom name="wall" type="box" size="0.002 0.015 0.015" contype="1" conaffinity="0" group="0"
            condim="1" solref="0.0006 1" solimp="0.99 0.99 0.001 0.5 2" rgba="0.6 0.65 0.7 1"/>
    </body>

    <!-- the manipulator's flange on a vertical slide (its own stiff position servo) -->
    <body name="arm" pos="0 0 0.21" gravcomp="1">
      <joint name="arm_z" type="slide" axis="0 0 1" range="-0.05 0.15"/>
      <inertial pos="0 0 0.02" mass="1.0" diaginertia="1e-3 1e-3 1e-3"/>
      <geom type="cylinder" size="0.03 0.04" pos="0 0 0.06" rgba="0.3 0.3 0.35 1"/>
      <!-- wrist F/T sensor between flange and palm; frame = world axes at rest -->
      <body name="palm" pos="0 0 0">
        <site name="ft_wrist" pos="0 0 0" size="0.004"/>
        <inertial pos="0 0 -0.005" mass="0.45" diaginertia="4e-4 4e-4 6e-4"/>
        <geom type="cylinder" size="0.06 0.006" pos="0 0 -0.004" rgba="0.35 0.35 0.4 1"/>
      <!-- thumb: base at azimuth 180 deg, curls toward the palm centre -->
      <body name="thumb_base" pos="-0.05 0 -0.01" xyaxes="0 0 -1 0 -1 0">
        <site name="thumb_base" size="0.003"/>
        <body name="thumb_knuckle">
          <joint name="thumb_abd" type="hinge" axis="0 0 1" range="-0.5 0.5" armature="0.00167088" damping="0.027848" frictionloss="0.08"/>
          <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
          <body name="thumb_proximal">
            <joint name="thumb_flex1" type="hinge" axis="0 1 0" range="-0.5 1.6" armature="0.0070688" damping="0.126229" frictionloss="0.08"/>
            <inertial pos="0.0325 0 0.004" mass="0.04" diaginertia="1.50833e-05 1.50833e-05 2e-6"/>
            <geom type="capsule" fromto="0.004 0 0.006 0.061 0 0.006" size="0.008" rgba="0.45 0.45 0.5 1"/>
            <body name="thumb_middle" pos="0.065 0 0">
              <joint name="thumb_flex2" type="hinge" axis="0 1 0" range="-0.5 1.6" armature="0.002" damping="0.0357143" frictionloss="0.08"/>
              <inertial pos="0.0275 0 0.004" mass="0.03" diaginertia="8.5625e-06 8.5625e-06 1.5e-6"/>
              <geom type="capsule" fromto="0.004 0 0.006 0.051 0 0.006" size="0.007" rgba="0.5 0.5 0.55 1"/>
              <body name="thumb_distal" pos="0.055 0 0">
                <joint name="thumb_flex3" type="hinge" axis="0 1 0" range="-0.5 1.6" armature="0.00106032" damping="0.017672" frictionloss="0.08"/>
                <inertial pos="0.021 0 0.006" mass="0.018" diaginertia="3.646e-06 3.646e-06 1e-6"/>
                <geom type="capsule" fromto="0.004 0 0.008 0.03 0 0.008" size="0.006" rgba="0.55 0.55 0.6 1"/>
                <!-- fingertip: pad carrier on the viscoelastic layer (slide along the pad normal);
                     F/T site ft_thumb at its origin, 4 mm behind the pad face -->
                <body name="thumb_tip" pos="0.042 0 0.004">
                  <joint name="thumb_tip" type="slide" axis="0 0 1" stiffness="2000" damping="5" range="-0.004 0.004"/>
                  <inertial pos="0 0 -0.002" mass="0.005" diaginertia="2e-7 2e-7 2e-7"/>
                  <site name="ft_thumb" pos="0 0 0" size="0.003"/>
                  <geom type="box" size="0.008 0.01 0.0015" pos="-0.004 0 0.0005" rgba="0.7 0.7 0.75 1"/>
                  <geom name="pad_thumb" class="pad" pos="0 0 -0.003" xyaxes="0 -1 0 -1 0 0"/>
                  <site name="pad_thumb_surface" pos="0 0 -0.004" xyaxes="0 -1 0 -1 0 0" size="0.002"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <!-- index: base at azimuth 35 deg, curls toward the palm centre -->
      <body name="index_base" pos="0.0409576 0.0286788 -0.01" xyaxes="0 0 -1 -0.573576 0.819152 0">
        <site name="index_base" size="0.003"/>
        <body name="index_knuckle">
          <joint name="index_abd" type="hinge" axis="0 0 1" range="-0.5 0.5" armature="0.00167088" damping="0.027848" frictionloss="0.08"/>
          <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
          <body name="index_proximal">
            <joint name="index_flex1" type="hinge" axis="0 1 0" range="-0.5 1.6" armature="0.0070688" damping="0.126229" frictionloss="0.08"/>
            <inertial pos="0.0325 0 0.004" mass="0.04" diaginertia="1.50833e-05 1.50833e-05 2e-6"/>
            <geom type="capsule" fromto="0.004 0 0.006 0.061 0 0.006" size="0.008" rgba="0.45 0.45 0.5 1"/>
            <body name="index_middle" pos="0.065 0 0">
              <joint name="index_flex2" type="hinge" axis="0 1 0" range="-0.5 1.6" armature="0.0012" damping="0.02" frictionloss="0.08"/>
              <inertial pos="0.0275 0 0.004" mass="0.03" diaginertia="8.5625e-06 8.5625e-06 1.5e-6"/>
              <geom type="capsule" fromto="0.004 0 0.006 0.051 0 0.006" size="0.007" rgba="0.5 0.5 0.55 1"/>
              <body name="index_distal" pos="0.055 0 0">
                <joint name="index_flex3" type="hinge" axis="0 1 0" range="-0.5 1.6" armature="0.00106032" damping="0.017672" frictionloss="0.08"/>
                <inertial pos="0.021 0 0.006" mass="0.018" diaginertia="3.646e-06 3.646e-06 1e-6"/>
                <geom type="capsule" fromto="0.004 0 0.008 0.03 0 0.008" size="0.006" rgba="0.55 0.55 0.6 1"/>
                <!-- fingertip: pad carrier on the viscoelastic layer (slide along the pad normal);
                     F/T site ft_index at its origin, 4 mm behind the pad face -->
                <body name="index_tip" pos="0.042 0 0.004">
                  <joint name="index_tip" type="slide" axis="0 0 1" stiffness="2000" damping="5" range="-0.004 0.004"/>
                  <inertial pos="0 0 -0.002" mass="0.005" diaginertia="2e-7 2e-7 2e-7"/>
                  <site name="ft_index" pos="0 0 0" size="0.003"/>
                  <geom type="box" size="0.008 0.01 0.0015" pos="-0.004 0 0.0005" rgba="0.7 0.7 0.75 1"/>
                  <geom name="pad_index" class="pad" pos="0 0 -0.003" xyaxes="0 -1 0 -1 0 0"/>
                  <site name="pad_index_surface" pos="0 0 -0.004" xyaxes="0 -1 0 -1 0 0" size="0.002"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      <!-- middle: base at azimuth -35 deg, curls toward the palm centre -->
      <body name="middle_base" pos="0.0409576 -0.0286788 -0.01" xyaxes="0 0 -1 0.573576 0.819152 0">
        <site name="middle_base" size="0.003"/>
        <body name="middle_knuckle">
          <joint name="middle_abd" type="hinge" axis="0 0 1" range="-0.5 0.5" armature="0.00167088" damping="0.027848" frictionloss="0.08"/>
          <inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
          <body name="middle_proximal">
            <joint name="middle_flex1" type="hinge" axis="0 1 0" range="-0.5 1.6" armature="0.0070688" damping="0.126229" frictionloss="0.08"/>
            <inertial pos="0.0325 0 0.004" mass="0.04" diaginertia="1.50833e-05 1.50833e-05 2e-6"/>
            <geom type="capsule" fromto="0.004 0 0.006 0.061 0 0.006" size="0.008" rgba="0.45 0.45 0.5 1"/>
            <body name="middle_middle" pos="0.065 0 0">
              <joint name="middle_flex2" type="hinge" axis="0 1 0" range="-0.5 1.6" armature="0.0012" damping="0.02" frictionloss="0.08"/>
              <inertial pos="0.0275 0 0.004" mass="0.03" diaginertia="8.5625e-06 8.5625e-06 1.5e-6"/>
              <geom type="capsule" fromto="0.004 0 0.006 0.051 0 0.006" size="0.007" rgba="0.5 0.5 0.55 1"/>
              <body name="middle_distal" pos="0.055 0 0">
                <joint name="middle_flex3" type="hinge" axis="0 1 0" range="-0.5 1.6" armature="0.00106032" damping="0.017672" frictionloss="0.08"/>
                <inertial pos="0.021 0 0.006" mass="0.018" diaginertia="3.646e-06 3.646e-06 1e-6"/>
                <geom type="capsule" fromto="0.004 0 0.008 0.03 0 0.008" size="0.006" rgba="0.55 0.55 0.6 1"/>
                <!-- fingertip: pad carrier on the viscoelastic layer (slide along the pad normal);
                     F/T site ft_middle at its origin, 4 mm behind the pad face -->
                <body name="middle_tip" pos="0.042 0 0.004">
                  <joint name="middle_tip" type="slide" axis="0 0 1" stiffness="2000" damping="5" range="-0.004 0.004"/>
                  <inertial pos="0 0 -0.002" mass="0.005" diaginertia="2e-7 2e-7 2e-7"/>
                  <site name="ft_middle" pos="0 0 0" size="0.003"/>
                  <geom type="box" size="0.008 0.01 0.0015" pos="-0.004 0 0.0005" rgba="0.7 0.7 0.75 1"/>
                  <geom name="pad_middle" class="pad" pos="0 0 -0.003" xyaxes="0 -1 0 -1 0 0"/>
                  <site name="pad_middle_surface" pos="0 0 -0.004" xyaxes="0 -1 0 -1 0 0" size="0.002"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- joint torques, written by World.set_joint_torque (the servo amps) -->
    <motor name="thumb_abd" joint="thumb_abd" gear="1"/>
    <motor name="thumb_flex1" joint="thumb_flex1" gear="1"/>
    <motor name="thumb_flex2" joint="thumb_flex2" gear="1"/>
    <motor name="thumb_flex3" joint="thumb_flex3" gear="1"/>
    <motor name="index_abd" joint="index_abd" gear="1"/>
    <motor name="index_flex1" joint="index_flex1" gear="1"/>
    <motor name="index_flex2" joint="index_flex2" gear="1"/>
    <motor name="index_flex3" joint="index_flex3" gear="1"/>
    <motor name="middle_abd" joint="middle_abd" gear="1"/>
    <motor name="middle_flex1" joint="middle_flex1" gear="1"/>
    <motor name="middle_flex2" joint="middle_flex2" gear="1"/>
    <motor name="middle_flex3" joint="middle_flex3" gear="1"/>
    <!-- the arm's position servo: kp (pos - z) + kv (vel - zdot) + ff; HandWorld.set_arm_target -->
    <pid name="arm" joint="arm_z" kp="1e6" kv="2000" input="pos vel ff"/>
  </actuator>

  <sensor>
    <force name="ft_thumb_force" site="ft_thumb"/>
    <torque name="ft_thumb_torque" site="ft_thumb"/>
    <force name="ft_index_force" site="ft_index"/>
    <torque name="ft_index_torque" site="ft_index"/>
    <force name="ft_middle_force" site="ft_middle"/>
    <torque name="ft_middle_torque" site="ft_middle"/>
    <force name="ft_wrist_force" site="ft_wrist"/>
    <torque name="ft_wrist_torque" site="ft_wrist"/>
  </sensor>
</mujoco>
