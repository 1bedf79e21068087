<!--
  td3x scene "open": the FR5 on a bare floor, for quick learning tests.

  The robot faces -x (with q1 = 0 the arm reaches along -x). Starts are drawn around the neutral
  UR-style home (upper arm up, forearm forward, tool down) +-0.3 rad (+-0.5 rad on J6); targets from a
  broad box in front of the robot: tcp 0.23-0.77 m from the shoulder (5th-95th percentile 0.33-0.71 m),
  x < 0, with many tool orientations.
  check_scene.py, 1000 samples per box: starts 100.0 % collision-free, targets 94.1 %.
-->
<mujoco model="fr5_open">
  <include file="../fr5.xml"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
    <quality shadowsize="4096"/>
  </visual>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.86 0.9 0.95" rgb2="0.4 0.46 0.55"
             width="512" height="3072"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86" rgb2="0.72 0.74 0.77"
             width="512" height="512" mark="edge" markrgb="0.62 0.62 0.62"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <light name="key" pos="1 -1 3" dir="-0.3 0.3 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <camera name="overview" pos="1.3 -1.1 1.3" xyaxes="0.543 0.840 0 -0.357 0.231 0.905"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor"/>
  </worldbody>

  <custom>
    <numeric name="td3x_home" data="0 -1.5708 1.5708 -1.5708 -1.5708 0"/>
    <numeric name="td3x_start_qlow" data="-0.3 -1.8708 1.2708 -1.8708 -1.8708 -0.5"/>
    <numeric name="td3x_start_qhigh" data="0.3 -1.2708 1.8708 -1.2708 -1.2708 0.5"/>
    <numeric name="td3x_target_qlow" data="-0.8 -2.0 1.3 -2.4 -2.3 -1.5"/>
    <numeric name="td3x_target_qhigh" data="0.8 -1.1 2.3 -0.8 -0.8 1.5"/>
    <numeric name="td3x_target_fallback" data="0 -1.55 1.8 -1.6 -1.55 0"/>
  </custom>
</mujoco>
