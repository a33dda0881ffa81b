<!-- A small Menagerie-style quadruped for the kinematics tests: 4 legs of other shapes than the
     biped's. The IMU site is offset and rotated on the trunk; each leg has its own axis
     convention: FL (x, y, y coordinate axes), FR (a hip body yawed by 90 degrees so its pitch axis
     is written as x), RL (tilted non-coordinate axes and a joint with a non-zero reference), RR
     (three hinges plus a telescopic slide shank, 4 joints). The feet are sites on joint-less foot
     bodies (as a URDF's fixed foot links compile with fusestatic off). -->
<mujoco model="quadruped_test">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002"/>
  <default>
    <joint damping="0.1" armature="0.01"/>
    <geom type="capsule" size="0.02" rgba="0.6 0.6 0.7 1"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="trunk" pos="0 0 0.45">
      <freejoint name="root"/>
      <geom type="box" size="0.2 0.08 0.05" mass="6"/>
      <site name="imu" pos="-0.02 0.03 0.01" quat="0.9914449 0.0436194 0.0871557 0.0436194"/>
      <body name="FL_hip" pos="0.19 0.05 0">
        <joint name="FL_abad" axis="1 0 0" range="-0.8 0.8"/>
        <geom fromto="0 0 0 0 0.08 0" mass="0.6"/>
        <body name="FL_thigh" pos="0 0.08 0">
          <joint name="FL_hip" axis="0 1 0" range="-1.5 2.5"/>
          <geom fromto="0 0 0 0 0 -0.21" mass="1.0"/>
          <body name="FL_calf" pos="0 0 -0.21">
            <joint name="FL_knee" axis="0 1 0" range="-2.7 -0.9"/>
            <geom fromto="0 0 0 0 0 -0.21" mass="0.2"/>
            <body name="FL_foot_link" pos="0 0 -0.21">
              <site name="FL_foot" pos="0 0 0" size="0.02"/>
            </body>
          </body>
        </body>
      </body>
      <body name="FR_hip" pos="0.19 -0.05 0" quat="0.7071068 0 0 0.7071068">
        <joint name="FR_abad" axis="0 -1 0" range="-0.8 0.8"/>
        <geom fromto="0 0 0 0.08 0 0" mass="0.6"/>
        <body name="FR_thigh" pos="0.08 0 0">
          <joint name="FR_hip" axis="1 0 0" range="-1.5 2.5"/>
          <geom fromto="0 0 0 0 0 -0.21" mass="1.0"/>
          <body name="FR_calf" pos="0 0 -0.21" euler="0 0.3 0">
            <joint name="FR_knee" axis="1 0 0" pos="0 0 0.01" range="-2.7 -0.9"/>
            <geom fromto="0 0 0 0 0 -0.21" mass="0.2"/>
            <site name="FR_foot" pos="0.01 0 -0.215" size="0.02"/>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.19 0.05 0">
        <joint name="RL_abad" axis="0.98 0 0.2" range="-0.8 0.8"/>
        <geom fromto="0 0 0 0 0.08 0" mass="0.6"/>
        <body name="RL_thigh" pos="0 0.08 0" euler="0.1 0 0">
          <joint name="RL_hip" axis="0.1 1 0.05" ref="0.4" range="-1.5 2.5"/>
          <geom fromto="0 0 0 0 0 -0.21" mass="1.0"/>
          <body name="RL_calf" pos="0 0 -0.21">
            <joint name="RL_knee" axis="0 1 0" range="-2.7 -0.9"/>
            <geom fromto="0 0 0 0 0 -0.21" mass="0.2"/>
            <body name="RL_foot_link" pos="0 0 -0.21" quat="0.9238795 0 0.3826834 0">
              <site name="RL_foot" pos="0.005 0 0" size="0.02"/>
            </body>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.19 -0.05 0">
        <joint name="RR_abad" axis="-1 0 0" range="-0.8 0.8"/>
        <geom fromto="0 0 0 0 -0.08 0" mass="0.6"/>
        <body name="RR_thigh" pos="0 -0.08 0">
          <joint name="RR_hip" axis="0 -1 0" range="-2.5 1.5"/>
          <geom fromto="0 0 0 0 0 -0.21" mass="1.0"/>
          <body name="RR_calf" pos="0 0 -0.21">
            <joint name="RR_knee" axis="0 -1 0" range="0.9 2.7"/>
            <geom fromto="0 0 0 0 0 -0.12" mass="0.15"/>
            <body name="RR_shank" pos="0 0 -0.12">
              <joint name="RR_telescope" type="slide" axis="0 0 -1" range="0 0.1"/>
              <geom fromto="0 0 0 0 0 -0.09" mass="0.05"/>
              <site name="RR_foot" pos="0 0 -0.09" size="0.02"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
