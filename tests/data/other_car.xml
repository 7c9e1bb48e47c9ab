<!-- A car written independently of car.xml, following only models/xml/README.md: different
     geometry (wheelbase 2.7 m, wheel radius 0.3 m), all-wheel drive, the chassis origin at the
     car's centre rather than the rear axle, knuckles with their own geoms, a 2.5 ms physics step,
     no cameras and other joint names. -->
<mujoco model="someone_elses_car">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0025" integrator="implicitfast"/>
  <custom>
    <numeric name="wheelbase" data="2.7"/>
    <numeric name="wheel_radius" data="0.3"/>
  </custom>
  <default>
    <geom contype="0" conaffinity="0"/>
    <default class="wheel">
      <geom type="cylinder" size="0.3 0.1" zaxis="0 1 0" mass="15" contype="1" conaffinity="1" friction="0.9"/>
      <joint type="hinge" axis="0 1 0" damping="0.2"/>
    </default>
  </default>
  <worldbody>
    <geom name="ground" type="plane" size="100 100 0.1" contype="1" conaffinity="1" rgba="0.5 0.5 0.5 1"/>
    <light pos="0 0 30" dir="0 0 -1" directional="true"/>
    <body name="chassis" pos="0 0 0.3">
      <joint name="float" type="free"/>
      <geom name="shell" type="box" size="2.1 0.8 0.3" pos="0 0 0.3" mass="1000" rgba="0.1 0.3 0.8 1"/>
      <site name="rear_axle" pos="-1.35 0 0"/>
      <body name="rl" pos="-1.35 0.75 0"><joint name="rl_spin" class="wheel"/><geom class="wheel"/></body>
      <body name="rr" pos="-1.35 -0.75 0"><joint name="rr_spin" class="wheel"/><geom class="wheel"/></body>
      <body name="fl_knuckle" pos="1.35 0.75 0">
        <joint name="steer_fl" type="hinge" axis="0 0 1" range="-0.6 0.6" damping="10"/>
        <geom type="sphere" size="0.05" mass="4"/>
        <body name="fl"><joint name="fl_spin" class="wheel"/><geom class="wheel"/></body>
      </body>
      <body name="fr_knuckle" pos="1.35 -0.75 0">
        <joint name="steer_fr" type="hinge" axis="0 0 1" range="-0.6 0.6" damping="10"/>
        <geom type="sphere" size="0.05" mass="4"/>
        <body name="fr"><joint name="fr_spin" class="wheel"/><geom class="wheel"/></body>
      </body>
    </body>
  </worldbody>
  <contact>
    <exclude body1="chassis" body2="fl"/>
    <exclude body1="chassis" body2="fr"/>
  </contact>
  <actuator>
    <position name="steer_fl" joint="steer_fl" kp="4000" kv="100"/>
    <position name="steer_fr" joint="steer_fr" kp="4000" kv="100"/>
    <velocity name="drive_rl" joint="rl_spin" kv="600" forcerange="-800 800"/>
    <velocity name="drive_rr" joint="rr_spin" kv="600" forcerange="-800 800"/>
    <velocity name="drive_fl" joint="fl_spin" kv="600" forcerange="-800 800"/>
    <velocity name="drive_fr" joint="fr_spin" kv="600" forcerange="-800 800"/>
  </actuator>
</mujoco>
