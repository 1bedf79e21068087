<!--
  td3x scene "pillars": six floor-to-ceiling pillars in a ring around the robot; the arm reaches out
  through one gap at the start and through another at the target.

  Pillars: vertical capsules of radius 0.06 m, 1.4 m tall (taller than the arm can reach), centres on a
  circle of radius 0.55 m about the J1 axis at azimuths 30, 90, ..., 330 deg; the gaps (0.43 m between
  surfaces) are at azimuths 0, 60, ..., 300 deg. The robot faces -x (azimuth 180 deg).
  Targets: the arm reaches out through the front gap (azimuth 180 deg), tcp 0.57-0.83 m from the J1
  axis. Starts: the arm reaches out through the gap at azimuth 60 deg (q1 about -2.1 rad). Every
  straight joint-space path from a start to a target sweeps through a pillar: the arm has to pull in,
  turn and reach out again. Home: upper arm up, forearm raised, inside the ring.
  check_scene.py, 1000 samples per box: starts 91.8 % collision-free, targets 88.9 %.
-->
<mujoco model="fr5_pillars">
  <include file="../fr5.xml"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
    <quality shadowsize="4096"/>
  </visual>

  <default>
    <default class="pillar">
      <geom type="capsule" size="0.06" material="concrete"/>
    </default>
  </default>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.86 0.9 0.95" rgb2="0.4 0.46 0.55"
             width="512" height="3072"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86" rgb2="0.72 0.74 0.77"
             width="512" height="512" mark="edge" markrgb="0.62 0.62 0.62"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="concrete" rgba="0.55 0.6 0.68 1" specular="0.3"/>
  </asset>

  <worldbody>
    <light name="key" pos="1 -1 3" dir="-0.3 0.3 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <camera name="overview" pos="1.0 -0.9 2.3" xyaxes="0.6 0.8 0 -0.64 0.48 0.6"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor"/>
    <geom name="obstacle_pillar_030" class="pillar" fromto="0.4763 0.275 0 0.4763 0.275 1.4"/>
    <geom name="obstacle_pillar_090" class="pillar" fromto="0 0.55 0 0 0.55 1.4"/>
    <geom name="obstacle_pillar_150" class="pillar" fromto="-0.4763 0.275 0 -0.4763 0.275 1.4"/>
    <geom name="obstacle_pillar_210" class="pillar" fromto="-0.4763 -0.275 0 -0.4763 -0.275 1.4"/>
    <geom name="obstacle_pillar_270" class="pillar" fromto="0 -0.55 0 0 -0.55 1.4"/>
    <geom name="obstacle_pillar_330" class="pillar" fromto="0.4763 -0.275 0 0.4763 -0.275 1.4"/>
  </worldbody>

  <custom>
    <numeric name="td3x_home" data="0 -2.0 1.2 -1.45 -1.6 0"/>
    <numeric name="td3x_start_qlow" data="-2.325 -1.139 0.718 -3.154 1.939 -1.5"/>
    <numeric name="td3x_start_qhigh" data="-1.925 -0.739 1.218 -1.954 3.049 1.5"/>
    <numeric name="td3x_target_qlow" data="-0.231 -1.153 0.728 -0.818 1.895 -1.5"/>
    <numeric name="td3x_target_qhigh" data="0.169 -0.753 1.228 0.382 3.049 1.5"/>
    <numeric name="td3x_target_fallback" data="-0.031 -0.953 0.978 -0.218 2.495 0"/>
  </custom>
</mujoco>
