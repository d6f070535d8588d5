<!-- Adapted from dm_control/suite/acrobot.xml (Apache-2.0; Coulom's model): two 1 m, 1 kg links, the elbow
     actuated, joint damping 0.05. Changes: the elbow motor is stronger (gear 25, torque in [-25, 25] N·m
     instead of 2: with 2 N·m the LQR catch region is a few hundredths of a radian); no floor, skybox, shadows or
     reflections; flat bright colours (one per link) on a black background; the links drawn thicker by massless
     visual geoms; a fixed side camera framing the full 2 m reach around the shoulder. -->
<mujoco model="vmorals-acrobot">
  <default>
    <joint damping=".05"/>
    <geom type="capsule" mass="1"/>
  </default>
  <option timestep="0.01" integrator="RK4">
    <flag constraint="disable" energy="enable"/>
  </option>
  <visual>
    <headlight ambient="0.6 0.6 0.6" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
    <quality shadowsize="0"/>
    <global offwidth="256" offheight="256"/>
    <rgba haze="0 0 0 1"/>
  </visual>
  <asset>
    <material name="upper" rgba="1 0.55 0.1 1" emission="0.5" specular="0" reflectance="0"/>
    <material name="lower" rgba="0.2 0.8 1 1" emission="0.5" specular="0" reflectance="0"/>
  </asset>
  <worldbody>
    <camera name="side" pos="0 -5.3 2" xyaxes="1 0 0 0 0 1" fovy="45"/>
    <body name="upper_arm" pos="0 0 2">
      <joint name="shoulder" type="hinge" axis="0 1 0"/>
      <geom name="upper_arm" fromto="0 0 0 0 0 1" size="0.05" rgba="0 0 0 0" group="3"/>
      <geom name="upper_visual" fromto="0 0 0 0 0 1" size="0.12" mass="0" contype="0" conaffinity="0" material="upper"/>
      <body name="lower_arm" pos="0 0 1">
        <joint name="elbow" type="hinge" axis="0 1 0"/>
        <geom name="lower_arm" fromto="0 0 0 0 0 1" size="0.049" rgba="0 0 0 0" group="3"/>
        <geom name="lower_visual" fromto="0 0 0 0 0 1" size="0.12" mass="0" contype="0" conaffinity="0" material="lower"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="elbow" joint="elbow" gear="25" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
