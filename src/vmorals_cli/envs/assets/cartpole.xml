<!-- Adapted from dm_control/suite/cartpole.xml (Apache-2.0): a 1 kg cart on a rail, a 0.1 kg, 1 m pole, motor
     gear 10 (force in [-10, 10] N). Changes: the rail is shorter (+-1 m, soft limits as dm_control), no floor, rails,
     skybox, shadows or reflections; flat bright colours on a black background; the pole drawn thicker by a massless
     visual geom; a fixed side camera that frames the rail and the pole in any position. -->
<mujoco model="vmorals-cartpole">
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
    <material name="cart" rgba="0.2 0.6 1 1" emission="0.5" specular="0" reflectance="0"/>
    <material name="pole" rgba="1 0.55 0.1 1" emission="0.5" specular="0" reflectance="0"/>
  </asset>
  <worldbody>
    <!-- +-2.15 m around the rail centre: the cart centre reaches +-1, a fallen pole 1 m beyond it -->
    <camera name="side" pos="0 -5.2 1" xyaxes="1 0 0 0 0 1" fovy="45"/>
    <body name="cart" pos="0 0 1">
      <joint name="slider" type="slide" limited="true" axis="1 0 0" range="-1 1" solreflimit=".08 1" damping="5e-4"/>
      <geom name="cart" type="box" size="0.2 0.15 0.1" mass="1" material="cart"/>
      <body name="pole_1">
        <joint name="hinge_1" type="hinge" axis="0 1 0" damping="2e-6"/>
        <geom name="pole_1" type="capsule" fromto="0 0 0 0 0 1" size="0.045" mass="0.1" rgba="0 0 0 0" group="3"/>
        <geom name="pole_visual" type="capsule" fromto="0 0 0 0 0 1" size="0.11" mass="0" contype="0"
              conaffinity="0" material="pole"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="slide" joint="slider" gear="10" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
