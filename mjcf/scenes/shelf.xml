<!--
  td3x scene "shelf": a 2 x 2 cubby shelf in front of the robot; targets are inside a cubby.

  The robot faces -x. The shelf's open front is the plane x = -0.55 m; it is 0.32 m deep (back panel
  at x = -0.87 .. -0.89), 1.04 m wide (side panels at y = +-0.5 .. +-0.52) and 1.18 m tall, with boards
  at z = 0.20-0.22, 0.67-0.69 and 1.14-1.16 and a vertical divider at y = 0: each cubby is
  0.45 m high, 0.49 m wide and 0.32 m deep inside.
  Targets: the tool reaches horizontally into the lower +y cubby (tcp x -0.73 .. -0.59, i.e. 0.04-0.18 m
  behind the front plane; y 0.13 .. 0.38; z 0.32 .. 0.52). Starts: the arm turned away to the -y side
  (q1 = 0.97 .. 2.17 rad, the rest around the UR-style home), tcp well outside the shelf. Every straight
  joint-space path from a start to a target hits the shelf; RRT-Connect finds detours in a few hundred
  iterations.
  check_scene.py, 1000 samples per box: starts 100.0 % collision-free, targets 74.1 %.
-->
<mujoco model="fr5_shelf">
  <include file="../fr5.xml"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
    <quality shadowsize="4096"/>
  </visual>

  <default>
    <default class="shelf">
      <geom type="box" material="wood"/>
    </default>
  </default>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.86 0.9 0.95" rgb2="0.4 0.46 0.55"
             width="512" height="3072"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86" rgb2="0.72 0.74 0.77"
             width="512" height="512" mark="edge" markrgb="0.62 0.62 0.62"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="wood" rgba="0.66 0.48 0.32 1" specular="0.2"/>
  </asset>

  <worldbody>
    <light name="key" pos="1 -1 3" dir="-0.3 0.3 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <camera name="overview" pos="1.4 0.9 1.3" xyaxes="-0.447 0.894 0 -0.382 -0.191 0.904"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor"/>
    <geom name="obstacle_board_bottom" class="shelf" pos="-0.71 0 0.21" size="0.16 0.5 0.01"/>
    <geom name="obstacle_board_middle" class="shelf" pos="-0.71 0 0.68" size="0.16 0.5 0.01"/>
    <geom name="obstacle_board_top" class="shelf" pos="-0.71 0 1.15" size="0.16 0.5 0.01"/>
    <geom name="obstacle_side_pos_y" class="shelf" pos="-0.71 0.51 0.59" size="0.16 0.01 0.59"/>
    <geom name="obstacle_side_neg_y" class="shelf" pos="-0.71 -0.51 0.59" size="0.16 0.01 0.59"/>
    <geom name="obstacle_back" class="shelf" pos="-0.88 0 0.59" size="0.01 0.52 0.59"/>
    <geom name="obstacle_divider" class="shelf" pos="-0.71 0 0.68" size="0.16 0.01 0.46"/>
  </worldbody>

  <custom>
    <numeric name="td3x_home" data="1.5708 -1.5708 1.5708 -1.5708 -1.5708 0"/>
    <numeric name="td3x_start_qlow" data="0.9708 -1.8708 1.2708 -1.8708 -1.8708 -0.5"/>
    <numeric name="td3x_start_qhigh" data="2.1708 -1.2708 1.8708 -1.2708 -1.2708 0.5"/>
    <numeric name="td3x_target_qlow" data="-0.696 -1.153 0.897 -0.322 0.71 -1.5"/>
    <numeric name="td3x_target_qhigh" data="-0.456 -0.913 1.197 0.278 1.31 1.5"/>
    <numeric name="td3x_target_fallback" data="-0.576 -1.033 1.047 -0.022 1.01 0"/>
  </custom>
</mujoco>
