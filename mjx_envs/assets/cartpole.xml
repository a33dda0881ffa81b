<!-- Single cart-pole after Gymnasium InvertedPendulum-v5: same cart and pole
     geometry, density-derived masses (cart 10.47 kg, pole 5.02 kg), joint
     damping 1, motor gear 100 with ctrl in [-3, 3] (so up to 300 N), rail
     +-1 m. Differences from Gymnasium, on purpose:
       * the hinge is unlimited (Gymnasium: +-90 deg) so the pole can swing
         through a full turn; theta = 0 is upright, +-pi is hanging;
       * the pole is exactly vertical at theta = 0 (Gymnasium tilts its
         capsule by 1 mm at the tip);
       * semi-implicit Euler at 10 ms (Gymnasium: RK4 at 20 ms); the env
         runs n_substeps of it per control step (default 4 -> 40 ms, which
         is Gymnasium's control period).
     Contacts are never needed (every geom has contype = conaffinity = 0). -->
<mujoco model="cartpole">
  <compiler inertiafromgeom="true" angle="radian"/>
  <option timestep="0.01" integrator="Euler">
    <flag contact="disable"/>
  </option>
  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <default>
    <joint damping="1"/>
    <geom contype="0" conaffinity="0" friction="1 0.1 0.1" rgba="0.7 0.7 0 1"/>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".2 .3 .4" rgb2=".1 .15 .2" width="300" height="300"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance=".2"/>
  </asset>
  <worldbody>
    <light name="top" pos="0 -1 3" dir="0 0.3 -1"/>
    <camera name="side" pos="0 -3.2 0.1" xyaxes="1 0 0 0 0 1"/>
    <geom name="floor" type="plane" pos="0 0 -0.8" size="4 4 0.1" material="grid"/>
    <geom name="rail" type="capsule" fromto="-1.1 0 0 1.1 0 0" size="0.02" rgba="0.3 0.3 0.7 1"/>
    <geom name="stop_left" type="box" pos="-1.1 0 0" size="0.02 0.05 0.08" rgba="0.7 0.2 0.2 1"/>
    <geom name="stop_right" type="box" pos="1.1 0 0" size="0.02 0.05 0.08" rgba="0.7 0.2 0.2 1"/>
    <body name="cart" pos="0 0 0">
      <joint name="slider" type="slide" axis="1 0 0" limited="true" range="-1 1"/>
      <geom name="cart" type="capsule" fromto="-0.1 0 0 0.1 0 0" size="0.1"/>
      <body name="pole" pos="0 0 0">
        <joint name="hinge" type="hinge" axis="0 1 0"/>
        <geom name="pole" type="capsule" fromto="0 0 0 0 0 0.6" size="0.049" rgba="0 0.7 0.7 1"/>
        <site name="tip" pos="0 0 0.6" size="0.01"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="slide" joint="slider" gear="100" ctrllimited="true" ctrlrange="-3 3"/>
  </actuator>
</mujoco>
