<!--
  td3x scene "overhead": a table in front of the robot, a wall behind it and an overhead bar across
  the table between the start and the target regions.

  The robot faces -x. Table: a block x -0.95 .. -0.35, y -0.5 .. 0.5, top at z = 0.25. Back wall:
  x -1.05 .. -1.0, y -0.8 .. 0.8, 1.3 m tall. Bar: a capsule of radius 0.035 m along y at x = -0.55,
  z = 0.70, from y = -0.55 to 0.55, on two posts standing on the table.
  Targets: beyond and below the bar, tool pointing down over the far half of the table (tcp x -0.85 ..
  -0.69, z 0.39 .. 0.54, the forearm passing under the bar). Starts: the arm raised on the near side,
  tcp above the bar's height (x -0.47 .. -0.16, z 0.74 .. 1.03). The bar lies on the straight line between
  the two regions: every straight joint-space path from a start to a target hits it.
  check_scene.py, 1000 samples per box: starts 90.2 % collision-free, targets 50.1 %.
-->
<mujoco model="fr5_overhead">
  <include file="../fr5.xml"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
    <quality shadowsize="4096"/>
  </visual>

  <default>
    <default class="table">
      <geom type="box" material="wood"/>
    </default>
    <default class="wall">
      <geom type="box" material="wall"/>
    </default>
    <default class="bar">
      <geom type="capsule" size="0.035" material="steel"/>
    </default>
  </default>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.86 0.9 0.95" rgb2="0.4 0.46 0.55"
             width="512" height="3072"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86" rgb2="0.72 0.74 0.77"
             width="512" height="512" mark="edge" markrgb="0.62 0.62 0.62"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="wood" rgba="0.58 0.44 0.32 1" specular="0.2"/>
    <material name="wall" rgba="0.78 0.78 0.75 1"/>
    <material name="steel" rgba="0.35 0.38 0.42 1" specular="0.6" shininess="0.6"/>
  </asset>

  <worldbody>
    <light name="key" pos="1 -1 3" dir="-0.3 0.3 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <camera name="overview" pos="1.3 -1.1 1.3" xyaxes="0.543 0.840 0 -0.357 0.231 0.905"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor"/>
    <geom name="obstacle_table" class="table" pos="-0.65 0 0.125" size="0.3 0.5 0.125"/>
    <geom name="obstacle_back_wall" class="wall" pos="-1.025 0 0.65" size="0.025 0.8 0.65"/>
    <geom name="obstacle_bar" class="bar" fromto="-0.55 -0.55 0.7 -0.55 0.55 0.7"/>
    <geom name="obstacle_bar_post_pos_y" class="bar" fromto="-0.55 0.55 0.25 -0.55 0.55 0.7"/>
    <geom name="obstacle_bar_post_neg_y" class="bar" fromto="-0.55 -0.55 0.25 -0.55 -0.55 0.7"/>
  </worldbody>

  <custom>
    <numeric name="td3x_home" data="0 -2.0 1.2 -1.45 -1.6 0"/>
    <numeric name="td3x_start_qlow" data="-0.33 -1.75 0.4 -1.7 -2.07 -1.5"/>
    <numeric name="td3x_start_qhigh" data="0.07 -1.45 0.8 -0.7 -1.07 1.5"/>
    <numeric name="td3x_target_qlow" data="-0.281 -0.943 0.433 -1.733 -1.971 -1.5"/>
    <numeric name="td3x_target_qhigh" data="0.019 -0.703 0.733 -0.933 -1.171 1.5"/>
    <numeric name="td3x_target_fallback" data="-0.131 -0.823 0.583 -1.333 -1.571 0"/>
  </custom>
</mujoco>
