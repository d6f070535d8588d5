<!-- Adapted from dm_control/suite/pendulum.xml (Apache-2.0): same physics (1 kg point mass on a 0.5 m massless
     pole, hinge damping 0.1, motor gear 1 with ctrl in [-1, 1], i.e. at most 1 N·m against up to 4.9 N·m of
     gravity torque). Rendering for masks: no floor, skybox, shadows or reflections; flat bright colours on a black
     background; the pole drawn thick by a massless visual geom; a fixed side camera framing the whole swing circle. -->
<mujoco model="vmorals-pendulum">
  <option timestep="0.01" integrator="RK4">
    <flag contact="disable" energy="enable"/>
  </option>
  <visual>
    <headlight ambient="0.6 0.6 0.6" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
    <quality shadowsize="0"/>
    <global offwidth="256" offheight="256"/>
    <rgba haze="0 0 0 1"/>
  </visual>
  <asset>
    <material name="pole" rgba="1 0.55 0.1 1" emission="0.5" specular="0" reflectance="0"/>
    <material name="mass" rgba="1 0.2 0.2 1" emission="0.5" specular="0" reflectance="0"/>
  </asset>
  <worldbody>
    <!-- the swing circle has radius 0.5 + 0.08: a 45-degree field of view at 1.5 m shows +-0.62 m -->
    <camera name="side" pos="0 -1.5 0" xyaxes="1 0 0 0 0 1" fovy="45"/>
    <body name="pole" pos="0 0 0">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.1"/>
      <geom name="pole" type="capsule" fromto="0 0 0 0 0 0.5" size="0.02" mass="0" rgba="0 0 0 0" group="3"/>
      <geom name="mass" type="sphere" pos="0 0 0.5" size="0.05" mass="1" rgba="0 0 0 0" group="3"/>
      <geom name="pole_visual" type="capsule" fromto="0 0 0 0 0 0.5" size="0.045" mass="0" contype="0"
            conaffinity="0" material="pole"/>
      <geom name="mass_visual" type="sphere" pos="0 0 0.5" size="0.08" mass="0" contype="0" conaffinity="0"
            material="mass"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="hinge" gear="1" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
