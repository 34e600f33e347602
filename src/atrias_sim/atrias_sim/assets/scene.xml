<!-- Scene for the planar ATRIAS: physics options, ground, light, side camera.
     Stepping stones are added per terrain by atrias_sim.world (MjSpec), textures by materials. -->
<mujoco model="atrias_stepping_stones">
  <!-- The robot: atrias_description/mjcf/atrias_planar.xml (generated from the parameter YAML). -->
  <include file="atrias_planar.xml"/>

  <!-- 0.5 ms steps with an elliptic friction cone, Newton solver and implicitfast integration:
       stiff, slip-resistant point-foot contact (docs/choices.md). -->
  <option timestep="0.0005" integrator="implicitfast" solver="Newton" cone="elliptic" impratio="10"
          iterations="50" tolerance="1e-10">
    <flag energy="enable"/>
  </option>

  <!-- A fixed scene size. MuJoCo's clip planes (znear, zfar times the extent) and the size of the
       rendered ground plane scale with the extent, which it would otherwise compute from the
       terrain: a longer walk clipped more of the camera's view. This is the extent the dataset
       sod-3 was rendered with (its 7-stone scene), so walks and dataset render alike: clip planes
       at 0.127 m and 637 m (the torso camera sees 0.9-4 m). -->
  <statistic extent="12.7314369" center="6 0 0.39"/>

  <visual>
    <map znear="0.01" zfar="50"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.4 0.4 0.4"/>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="1024"/>
  </visual>

  <default>
    <default class="terrain">
      <geom friction="1.0 0.005 0.0001" solref="0.002 1" solimp="0.95 0.99 0.001" condim="3"/>
    </default>
  </default>

  <asset>
    <!-- Sky for the side view only: the torso camera's top edge stays 30 deg below the horizon. -->
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.62 0.72 0.86" rgb2="0.25 0.3 0.38" width="256" height="256"/>
    <texture name="ground_grid" type="2d" builtin="checker" rgb1="0.35 0.42 0.3" rgb2="0.3 0.36 0.26" width="256" height="256"/>
    <material name="ground_default" texture="ground_grid" texrepeat="8 8"/>
    <material name="stone_default" rgba="0.55 0.55 0.52 1"/>
  </asset>

  <worldbody>
    <!-- The ground lies 0.15 m below the stone tops: a foot that misses a stone falls. -->
    <geom name="ground" class="terrain" type="plane" size="0 0 0.05" material="ground_default" conaffinity="14"/>
    <!-- Moved per image onto a 6 m dome around the current stone, pointing at it. -->
    <light name="dome" mode="fixed" pos="0 0 6" dir="0 0 -1" cutoff="70" exponent="1" diffuse="0.75 0.75 0.72"
           specular="0.1 0.1 0.1" castshadow="false"/>
    <camera name="side" mode="trackcom" pos="0.3 -3.0 0.5" xyaxes="1 0 0 0 0.3 1"/>
  </worldbody>
</mujoco>
