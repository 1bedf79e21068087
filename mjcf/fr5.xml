<!--
  Fairino FR5 six-axis arm for td3x: kinematics, collision capsules, inertias and position servos.

  Meant to be <include>d by a scene (mjcf/scenes/*.xml); it also compiles alone (MuJoCo's default
  options then apply; <option> belongs to the scenes).

  Kinematics: standard DH, T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i), with
    d1 = 0.152, a2 = -0.425, a3 = -0.395, d4 = 0.102, d5 = 0.102, d6 = 0.100 (m),
    alpha = (pi/2, 0, 0, pi/2, -pi/2, 0), every other a/d zero.
  Body link{i} sits at DH frame {i-1}; its hinge j{i} turns about that frame's z axis; the child body's
  pos/quat is Tz(d_i) Tx(a_i) Rx(alpha_i), i.e. pos = (a_i, 0, d_i) and quat = Rx(alpha_i). The site
  `tcp` is DH frame {6}: pos (0, 0, d6) in link6, identity rotation. The model's zero pose is DH's zero
  pose: no joint offsets. In the zero pose the arm lies stretched along the base's -x axis (a2, a3 < 0),
  so a scene's "front" is -x.

  Collision capsules (geom group 3, contype = conaffinity = 0: MuJoCo contacts stay off, td3x computes
  distances itself), named <body>_cap or <body>_cap<k>, in each body's frame (= DH frame {i-1} turned
  by theta_i). Shapes follow the FR5 / UR5 layout: the upper arm runs 0.135 m along the J2 axis from the
  arm plane (the URDF puts the upper arm's centre of mass at z = 0.1346), the forearm runs in the arm
  plane (z = 0) and the wrist offset d4 carries the three wrist housings.
    base_cap     base flange, z 0 .. 0.02, r 0.065 (it stands on the floor and never moves: the env
                 checks it against neither the floor nor obstacles, only in the self pairs below)
    link1_cap    shoulder column on the J1 axis, z 0.07 .. 0.152, r 0.06 (its height never changes:
                 not checked against the floor)
    link2_cap0   J2 housing on the J2 axis, from the J1 axis to the upper-arm plane, r 0.06 (its height
                 never changes either: always 0.092 m above the floor)
    link2_cap1   upper arm, 0.425 m long at z = 0.135, r 0.055
    link2_cap2   J3 (elbow) housing on the J3 axis, z 0 .. 0.135, r 0.05
    link3_cap    forearm, 0.395 m long in the arm plane, r 0.05 (its end also covers the J4 housing)
    link4_cap    wrist 1, on the J4 axis from z 0.03 to the J5 axis (z = d4), r 0.045
    link5_cap    wrist 2, on the J5 axis from the J4 axis to the J6 axis (0 .. d5), r 0.045
    link6_cap    wrist 3 and flange, on the J6 axis from the J5 axis to 0.05 m beyond the flange
                 (0 .. d6 + 0.05 = 0.15), r 0.045: a short tool is covered; the tcp stays at the flange.

  Self-collision pairs (custom text td3x_self_collision_pairs, "geomA:geomB" separated by white
  space; a pair collides when its capsules touch, distance <= 0, with no r_D margin): every pair of
  capsules on bodies at least two apart in the chain (base-link2..6, link1-link3..6, link2-link4..6,
  link3-link5..6, link4-link6), 23 pairs, less four. Checked by sampling 20,000 uniform in-limit
  configurations with mujoco.mj_geomDistance (experiments/tools/check_scene.py, pairs option):
  no pair overlaps structurally (in the zero pose every pair is at least 0.007 m apart), and the four
  left out keep the same distance in every configuration, so they can never collide:
    base_cap:link2_cap0   0.007 m: the J2 housing lies on the J2 axis right above the base flange;
                          turning J1 or J2 leaves both where they are.
    link3_cap:link5_cap   0.007 m: link5 lies in the plane z = d4 of the forearm's frame, parallel to
                          the forearm at z = 0.
    link4_cap:link6_cap   0.012 m: link4 and link6 both lie in planes normal to the J5 axis, d5 apart.
    link2_cap2:link4_cap  0.300 m: the elbow housing and wrist 1 lie on the parallel J3 and J4 axes,
                          the forearm's length apart.
  The 19 listed pairs do overlap in part of the joint space, each in at most 3 % of uniform samples
  except link3_cap:link6_cap (13 %: the flange and tool swung back onto the forearm, which the real arm
  also hits); those are genuine self-collisions. base_cap:link2_cap1 (>= 0.015 m), link2_cap2 with
  link5_cap or link6_cap (>= 0.12 m) and link2_cap0/link2_cap1 with link4_cap (>= 0.04 m, held apart
  by the J3 limit) never collided in the samples but are kept: their distance changes with the
  configuration (a wider J3 range, for one, would bring them together).

  Inertias: explicit, FR5-plausible (22 kg in all; centres of mass where the maker's URDF puts them).
  Joints: damping 2 (J1-J3) / 0.5 (J4-J6) N m s/rad, armature 0.2 / 0.05 kg m^2 (reflected rotor
  inertia of the harmonic drives; it also keeps the light wrist stable at stiff gains).
  Actuators: one position servo a{i} per joint, ctrlrange = joint range, forcerange +-150 N m (J1-J3),
  +-28 N m (J4-J6) as in the maker's URDF. kp is stiff enough that gravity sags a joint by at most
  0.002 rad (J2 holds up to 53 N m with kp = 30000 N m/rad) and kv makes the servos about critically
  damped or over-damped across poses. With timestep 0.002 s and implicitfast they track a 0.1 rad step
  to within 0.005 rad after 0.3 s (settling in 0.06-0.15 s, overshoot below 2 %) under gravity;
  tests/test_mjcf.py checks it.
-->
<mujoco model="fr5">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="fr5">
      <joint type="hinge" axis="0 0 1" limited="true" damping="2" armature="0.2"/>
      <default class="fr5_wrist">
        <joint damping="0.5" armature="0.05"/>
      </default>
      <default class="fr5_cap">
        <geom type="capsule" group="3" contype="0" conaffinity="0" mass="0" rgba="1 0.4 0.1 0.3"/>
      </default>
      <default class="fr5_vis">
        <geom group="1" contype="0" conaffinity="0" mass="0" material="fr5_white"/>
        <default class="fr5_vis_dark">
          <geom material="fr5_dark"/>
        </default>
      </default>
    </default>
  </default>

  <asset>
    <material name="fr5_white" rgba="0.9 0.92 0.93 1" specular="0.4" shininess="0.5"/>
    <material name="fr5_dark" rgba="0.2 0.22 0.25 1" specular="0.3" shininess="0.3"/>
  </asset>

  <worldbody>
    <body name="base" pos="0 0 0" childclass="fr5">
      <inertial pos="0 0 0.04" mass="4.9" diaginertia="0.011 0.011 0.012"/>
      <geom name="base_cap" class="fr5_cap" fromto="0 0 0 0 0 0.02" size="0.065"/>
      <geom name="base_vis" class="fr5_vis_dark" type="cylinder" fromto="0 0 0 0 0 0.07"
            size="0.075"/>

      <body name="link1" pos="0 0 0">
        <joint name="j1" range="-3.05432619099008 3.05432619099008"/>
        <inertial pos="0 -0.004 0.13" mass="3.7" diaginertia="0.0105 0.0105 0.0068"/>
        <geom name="link1_cap" class="fr5_cap" fromto="0 0 0.07 0 0 0.152" size="0.06"/>
        <geom name="link1_vis" class="fr5_vis" type="capsule" fromto="0 0 0.07 0 0 0.152"
              size="0.058"/>

        <body name="link2" pos="0 0 0.152" quat="0.7071067811865476 0.7071067811865476 0 0">
          <joint name="j2" range="-4.62512251778497 1.48352986419518"/>
          <inertial pos="-0.2125 0 0.1346" mass="8.4" diaginertia="0.013 0.14 0.14"/>
          <geom name="link2_cap0" class="fr5_cap" fromto="0 0 0 0 0 0.135" size="0.06"/>
          <geom name="link2_cap1" class="fr5_cap" fromto="0 0 0.135 -0.425 0 0.135" size="0.055"/>
          <geom name="link2_cap2" class="fr5_cap" fromto="-0.425 0 0 -0.425 0 0.135" size="0.05"/>
          <geom name="link2_vis0" class="fr5_vis" type="capsule" fromto="0 0 0 0 0 0.135"
                size="0.058"/>
          <geom name="link2_vis1" class="fr5_vis" type="capsule" fromto="0 0 0.135 -0.425 0 0.135"
                size="0.05"/>
          <geom name="link2_vis2" class="fr5_vis" type="capsule" fromto="-0.425 0 0 -0.425 0 0.135"
                size="0.048"/>

          <body name="link3" pos="-0.425 0 0">
            <joint name="j3" range="-2.79252680319093 2.79252680319093"/>
            <inertial pos="-0.188 0 0.0066" mass="2.3" diaginertia="0.0025 0.031 0.031"/>
            <geom name="link3_cap" class="fr5_cap" fromto="0 0 0 -0.395 0 0" size="0.05"/>
            <geom name="link3_vis" class="fr5_vis" type="capsule" fromto="0 0 0 -0.395 0 0"
                  size="0.042"/>

            <body name="link4" pos="-0.395 0 0">
              <joint name="j4" class="fr5_wrist" range="-4.62512251778497 1.48352986419518"/>
              <inertial pos="0 -0.004 0.097" mass="1.2" diaginertia="0.0016 0.0016 0.0012"/>
              <geom name="link4_cap" class="fr5_cap" fromto="0 0 0.03 0 0 0.102" size="0.045"/>
              <geom name="link4_vis" class="fr5_vis" type="capsule" fromto="0 0 0.03 0 0 0.102"
                    size="0.042"/>

              <body name="link5" pos="0 0 0.102" quat="0.7071067811865476 0.7071067811865476 0 0">
                <joint name="j5" class="fr5_wrist" range="-3.05432619099008 3.05432619099008"/>
                <inertial pos="0 0.004 0.098" mass="1.2" diaginertia="0.0016 0.0016 0.0012"/>
                <geom name="link5_cap" class="fr5_cap" fromto="0 0 0 0 0 0.102" size="0.045"/>
                <geom name="link5_vis" class="fr5_vis" type="capsule" fromto="0 0 0 0 0 0.102"
                      size="0.042"/>

                <body name="link6" pos="0 0 0.102"
                      quat="0.7071067811865476 -0.7071067811865476 0 0">
                  <joint name="j6" class="fr5_wrist" range="-3.05432619099008 3.05432619099008"/>
                  <inertial pos="0 0 0.076" mass="0.3" diaginertia="0.00016 0.00016 0.00024"/>
                  <geom name="link6_cap" class="fr5_cap" fromto="0 0 0 0 0 0.15" size="0.045"/>
                  <geom name="link6_vis" class="fr5_vis" type="capsule" fromto="0 0 0 0 0 0.085"
                        size="0.042"/>
                  <geom name="flange_vis" class="fr5_vis_dark" type="cylinder"
                        fromto="0 0 0.085 0 0 0.1" size="0.032"/>
                  <site name="tcp" pos="0 0 0.1" size="0.01" rgba="1 0 0 1"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="a1" joint="j1" kp="20000" kv="600" ctrlrange="-3.05432619099008 3.05432619099008"
              forcerange="-150 150"/>
    <position name="a2" joint="j2" kp="30000" kv="1200" ctrlrange="-4.62512251778497 1.48352986419518"
              forcerange="-150 150"/>
    <position name="a3" joint="j3" kp="15000" kv="300" ctrlrange="-2.79252680319093 2.79252680319093"
              forcerange="-150 150"/>
    <position name="a4" joint="j4" kp="2000" kv="40" ctrlrange="-4.62512251778497 1.48352986419518"
              forcerange="-28 28"/>
    <position name="a5" joint="j5" kp="2000" kv="40" ctrlrange="-3.05432619099008 3.05432619099008"
              forcerange="-28 28"/>
    <position name="a6" joint="j6" kp="2000" kv="40" ctrlrange="-3.05432619099008 3.05432619099008"
              forcerange="-28 28"/>
  </actuator>

  <custom>
    <!-- theta_max' (rad/s), from the maker's URDF (180 deg/s on every axis). -->
    <numeric name="td3x_max_joint_velocity" data="3.15 3.15 3.15 3.2 3.2 3.2"/>
    <!-- theta_max'' (rad/s^2): not published by the maker. A chosen default, so that full speed is
         reached in about 0.3 s; the env can override it. -->
    <numeric name="td3x_max_joint_acceleration" data="10 10 10 10 10 10"/>
    <text name="td3x_self_collision_pairs"
          data="base_cap:link2_cap1 base_cap:link2_cap2 base_cap:link3_cap base_cap:link4_cap
                base_cap:link5_cap base_cap:link6_cap link1_cap:link3_cap link1_cap:link4_cap
                link1_cap:link5_cap link1_cap:link6_cap link2_cap0:link4_cap link2_cap0:link5_cap
                link2_cap0:link6_cap link2_cap1:link4_cap link2_cap1:link5_cap link2_cap1:link6_cap
                link2_cap2:link5_cap link2_cap2:link6_cap link3_cap:link6_cap"/>
  </custom>
</mujoco>
