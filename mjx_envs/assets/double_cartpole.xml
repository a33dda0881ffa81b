<!-- Double cart-pole after Gymnasium InvertedDoublePendulum-v5: cart capsule
     (10.47 kg), two 0.6 m links (capsules r = 0.045 m, 4.20 kg each from
     density 1000), joint damping 0.05, motor gear 500 with ctrl in [-1, 1]
     (up to 500 N), rail +-1 m. Differences from Gymnasium, on purpose:
       * both hinges are unlimited (they already are in Gymnasium) and the
         tiny lateral gravity Gymnasium uses (1e-5 m/s^2 along x) is dropped;
       * semi-implicit Euler at 10 ms (Gymnasium: RK4 at 10 ms); the env runs
         n_substeps of it per control step (default 5 -> 50 ms, Gymnasium's
         control period).
     theta1 is the first link from vertical (0 = up), theta2 the second link
     relative to the first, so theta1 + theta2 is the second link's absolute
     angle. The tip height y is measured from the cart's hinge (max 1.2 m). -->
<mujoco model="double_cartpole">
  <compiler inertiafromgeom="true" angle="radian"/>
  <option timestep="0.01" integrator="Euler">
    <flag contact="disable"/>
  </option>
  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <default>
    <joint damping="0.05"/>
    <geom contype="0" conaffinity="0" friction="1 0.1 0.1" rgba="0.7 0.7 0 1"/>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".2 .3 .4" rgb2=".1 .15 .2" width="300" height="300"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance=".2"/>
  </asset>
  <worldbody>
    <light name="top" pos="0 -1 3.5" dir="0 0.3 -1"/>
    <camera name="side" pos="0 -4.2 0.1" xyaxes="1 0 0 0 0 1"/>
    <geom name="floor" type="plane" pos="0 0 -1.4" size="4 4 0.1" material="grid"/>
    <geom name="rail" type="capsule" fromto="-1.1 0 0 1.1 0 0" size="0.02" rgba="0.3 0.3 0.7 1"/>
    <geom name="stop_left" type="box" pos="-1.1 0 0" size="0.02 0.05 0.08" rgba="0.7 0.2 0.2 1"/>
    <geom name="stop_right" type="box" pos="1.1 0 0" size="0.02 0.05 0.08" rgba="0.7 0.2 0.2 1"/>
    <body name="cart" pos="0 0 0">
      <joint name="slider" type="slide" axis="1 0 0" limited="true" range="-1 1"/>
      <geom name="cart" type="capsule" fromto="-0.1 0 0 0.1 0 0" size="0.1"/>
      <body name="pole" pos="0 0 0">
        <joint name="hinge" type="hinge" axis="0 1 0"/>
        <geom name="pole" type="capsule" fromto="0 0 0 0 0 0.6" size="0.045" rgba="0 0.7 0.7 1"/>
        <body name="pole2" pos="0 0 0.6">
          <joint name="hinge2" type="hinge" axis="0 1 0"/>
          <geom name="pole2" type="capsule" fromto="0 0 0 0 0 0.6" size="0.045" rgba="0 0.7 0.7 1"/>
          <site name="tip" pos="0 0 0.6" size="0.01"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="slide" joint="slider" gear="500" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
