<!-- Point-foot biped, 3 joints per leg, modelled on the report's robot (a LimX
     P1-class point-foot biped). Written here from primitive geoms and the
     published mass/geometry figures:
       base 6.64 kg, principal inertia (0.106, 0.068, 0.060) kg m^2,
            COM (-0.015, 0, -0.006) m;
       abduction joint (about x) at (0.0014, +-0.095, -0.0778) on the base,
            abduction link 1.44 kg;
       hip pitch joint (about y) at (-0.071, +-0.019, 0) from the abduction
            joint, thigh 2.10 kg;
       knee joint (about y) at (-0.15, -+0.019, -0.2598) from the hip
            (thigh 0.30 m), shank 0.62 kg;
       sphere foot r = 0.03 m at (0.15, 0, -0.26) from the knee (shank 0.30 m).
     With every joint at 0 the foot centre is 0.5976 m below the base origin,
     so the standing base height is 0.6276 m (foot resting on the floor).
     Link inertias other than the base's are not published: they are those
     of uniform rods (thigh, shank) and a compact block (abduction link)
     of the given masses, about the link's centre.
     The report's foot-height constant h = 0.037062 m (its eq. 17) is its
     URDF's foot-frame height; here the foot centre of a standing foot is at
     the sphere radius, 0.03 m, and the estimator uses the model's value.
     Motors: +-80 N m, direct torque (gear 1), armature 0.02 kg m^2 for the
     reflected rotor inertia of a geared actuator. Physics step 1 ms.
     Only the two feet collide (with the floor): what the estimator and the
     walking controller need, and what keeps MJX fast. A fall is detected by
     the base height / tilt, not by body-floor contact. -->
<mujoco model="pointfoot_biped">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="Euler" iterations="4" ls_iterations="6" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>
  <visual>
    <global offwidth="640" offheight="480"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <default>
    <joint armature="0.02" damping="0.05"/>
    <geom contype="0" conaffinity="0" rgba="0.75 0.75 0.8 1"/>
    <motor ctrlrange="-80 80" gear="1"/>
    <site rgba="1 0 0 0.3"/>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".2 .3 .4" rgb2=".1 .15 .2" width="300" height="300"/>
    <material name="grid" texture="grid" texrepeat="40 40" reflectance=".1"/>
  </asset>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="60 60 0.1" material="grid" contype="1" conaffinity="0" friction="0.8 0.02 0.001"/>
    <body name="base" pos="0 0 0.6276">
      <camera name="track" mode="trackcom" pos="0.4 -2.4 0.3" xyaxes="1 0.17 0 0 0 1"/>
      <freejoint name="root"/>
      <inertial pos="-0.015 0 -0.006" mass="6.64" diaginertia="0.106 0.068 0.060"/>
      <geom name="torso" type="box" size="0.09 0.13 0.08" pos="-0.015 0 0" rgba="0.3 0.35 0.45 1"/>
      <site name="imu" pos="0 0 0" size="0.01"/>

      <body name="abad_L" pos="0.0014 0.095 -0.0778">
        <joint name="abad_L" axis="1 0 0" range="-0.6 0.6"/>
        <inertial pos="-0.04 0.01 0" mass="1.44" diaginertia="0.0016 0.0022 0.0022"/>
        <geom type="capsule" fromto="0 0 0 -0.071 0.019 0" size="0.035"/>
        <body name="thigh_L" pos="-0.071 0.019 0">
          <joint name="hip_L" axis="0 1 0" range="-1.6 1.6"/>
          <inertial pos="-0.075 -0.0095 -0.1299" mass="2.10" fullinertia="0.012465 0.016224 0.004826 -0.000484 -0.006616 -0.000838"/>
          <geom type="capsule" fromto="0 0 0 -0.15 -0.019 -0.2598" size="0.03"/>
          <body name="shank_L" pos="-0.15 -0.019 -0.2598">
            <joint name="knee_L" axis="0 1 0" range="-1.4 1.6"/>
            <inertial pos="0.075 0 -0.13" mass="0.62" fullinertia="0.003555 0.004705 0.001250 0 0.001993 0"/>
            <geom type="capsule" fromto="0 0 0 0.15 0 -0.26" size="0.018"/>
            <geom name="foot_L" type="sphere" pos="0.15 0 -0.26" size="0.03" contype="0" conaffinity="1" condim="3" rgba="0.2 0.2 0.2 1"/>
            <site name="foot_L" pos="0.15 0 -0.26" size="0.032" type="sphere"/>
          </body>
        </body>
      </body>

      <body name="abad_R" pos="0.0014 -0.095 -0.0778">
        <joint name="abad_R" axis="1 0 0" range="-0.6 0.6"/>
        <inertial pos="-0.04 -0.01 0" mass="1.44" diaginertia="0.0016 0.0022 0.0022"/>
        <geom type="capsule" fromto="0 0 0 -0.071 -0.019 0" size="0.035"/>
        <body name="thigh_R" pos="-0.071 -0.019 0">
          <joint name="hip_R" axis="0 1 0" range="-1.6 1.6"/>
          <inertial pos="-0.075 0.0095 -0.1299" mass="2.10" fullinertia="0.012465 0.016224 0.004826 0.000484 -0.006616 0.000838"/>
          <geom type="capsule" fromto="0 0 0 -0.15 0.019 -0.2598" size="0.03"/>
          <body name="shank_R" pos="-0.15 0.019 -0.2598">
            <joint name="knee_R" axis="0 1 0" range="-1.4 1.6"/>
            <inertial pos="0.075 0 -0.13" mass="0.62" fullinertia="0.003555 0.004705 0.001250 0 0.001993 0"/>
            <geom type="capsule" fromto="0 0 0 0.15 0 -0.26" size="0.018"/>
            <geom name="foot_R" type="sphere" pos="0.15 0 -0.26" size="0.03" contype="0" conaffinity="1" condim="3" rgba="0.2 0.2 0.2 1"/>
            <site name="foot_R" pos="0.15 0 -0.26" size="0.032" type="sphere"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="abad_L" joint="abad_L"/>
    <motor name="hip_L" joint="hip_L"/>
    <motor name="knee_L" joint="knee_L"/>
    <motor name="abad_R" joint="abad_R"/>
    <motor name="hip_R" joint="hip_R"/>
    <motor name="knee_R" joint="knee_R"/>
  </actuator>
  <sensor>
    <framequat name="imu_quat" objtype="site" objname="imu"/>
    <gyro name="imu_gyro" site="imu"/>
    <accelerometer name="imu_acc" site="imu"/>
    <touch name="touch_L" site="foot_L"/>
    <touch name="touch_R" site="foot_R"/>
  </sensor>
</mujoco>
