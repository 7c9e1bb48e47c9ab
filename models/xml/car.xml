<!--
  mjx-vehicle default car: the paper's geometry (wheelbase 2.5 m) as a MuJoCo multibody.
  Frame conventions follow models/xml/README.md (the naming contract): the chassis body's origin,
  and its site rear_axle, sit at the centre of the rear axle, x forward, y left, z up.
-->
<mujoco model="car">
  <!-- Radians everywhere: the plant, the contract and the config speak radians. -->
  <compiler angle="radian" autolimits="true"/>

  <!-- 5 ms physics step = 10 substeps per 50 ms control period (the plant checks the ratio).
       implicitfast integrates actuator damping (the stiff drive and steering loops) implicitly,
       so a 5 ms step stays stable; pyramidal cones with condim 3 are the fast contact setting. -->
  <option timestep="0.005" integrator="implicitfast" cone="pyramidal" gravity="0 0 -9.81"/>

  <custom>
    <numeric name="wheelbase" data="2.5"/>
    <numeric name="wheel_radius" data="0.33"/>
  </custom>

  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.32 0.34 0.36" rgb2="0.26 0.28 0.30"
             width="512" height="512" mark="edge" markrgb="0.45 0.47 0.5"/>
    <material name="grid" texture="grid" texrepeat="40 40"/>
    <material name="paint" rgba="0.75 0.12 0.1 1"/>
    <material name="glass" rgba="0.2 0.3 0.4 1"/>
    <material name="tyre" rgba="0.08 0.08 0.08 1"/>
    <material name="hub" rgba="0.7 0.7 0.72 1"/>
  </asset>

  <default>
    <!-- Tyres: Coulomb friction 1.0 (dry asphalt); condim 3 has no torsional friction, which keeps
         the steering free of scrub torque and the contacts cheap. Only tyres touch the floor:
         contype 1 / conaffinity 0 collides with the floor (conaffinity 3) and with nothing else,
         so there is no wheel-chassis or wheel-wheel self-collision. -->
    <default class="tyre">
      <geom type="cylinder" size="0.33 0.11" zaxis="0 1 0" mass="20" friction="1.0 0.005 0.0001"
            condim="3" contype="1" conaffinity="0" material="tyre"/>
    </default>
    <default class="spin">
      <!-- Wheel spin about the axle (+y), so positive spin rolls the car forward. -->
      <joint type="hinge" axis="0 1 0" damping="0.5" armature="0.05"/>
    </default>
    <default class="steer">
      <!-- Steering knuckles turn about the vertical; ±0.65 rad is a production car's lock. The armature
           stands for the steering rack's inertia and keeps the stiff servo stable at a 5 ms step. -->
      <joint type="hinge" axis="0 0 1" range="-0.65 0.65" damping="20" armature="2"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" mass="0"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" directional="true" pos="0 0 50" dir="-0.3 -0.2 -1" diffuse="0.8 0.8 0.8" castshadow="false"/>
    <!-- The floor collides with tyres (contype bit 1) and with the chassis box (bit 2, for rollovers). -->
    <geom name="floor" type="plane" size="200 200 0.1" material="grid" contype="0" conaffinity="3"/>
    <camera name="top" pos="0 0 55" xyaxes="1 0 0 0 1 0" fovy="45"/>

    <!-- Starts at axle height; the plant places it on the path at reset. -->
    <body name="chassis" pos="0 0 0.33">
      <freejoint name="root"/>
      <site name="rear_axle" pos="0 0 0" size="0.05" rgba="1 1 0 1"/>
      <!-- Body shell: 4.4 m x 1.7 m, 1200 kg, centred between the axles (50/50 weight split), centre
           of mass 0.58 m above the ground. Its inertia follows from the box (Izz ≈ 2200 kg m²).
           contype 2 touches only the floor. -->
      <geom name="body" type="box" size="2.2 0.85 0.35" pos="1.25 0 0.25" mass="1200"
            contype="2" conaffinity="0" material="paint"/>
      <geom name="cabin" class="visual" type="box" size="1.0 0.75 0.25" pos="1.0 0 0.85" material="glass"/>
      <!-- Chase camera, fixed to the chassis: it turns with the car. -->
      <camera name="chase" pos="-7.5 0 3.8" xyaxes="0 -1 0 0.42 0 0.91" fovy="55"/>

      <!-- Rear axle: driven wheels, track 1.6 m. -->
      <body name="rear_left_wheel" pos="0 0.8 0">
        <joint name="rear_left_spin" class="spin"/>
        <geom name="rear_left_tyre" class="tyre"/>
        <geom class="visual" type="cylinder" size="0.2 0.115" zaxis="0 1 0" material="hub"/>
      </body>
      <body name="rear_right_wheel" pos="0 -0.8 0">
        <joint name="rear_right_spin" class="spin"/>
        <geom name="rear_right_tyre" class="tyre"/>
        <geom class="visual" type="cylinder" size="0.2 0.115" zaxis="0 1 0" material="hub"/>
      </body>

      <!-- Front axle, 2.5 m ahead: a steering knuckle per side (Ackermann angles set by the plant),
           each carrying a free-rolling wheel. -->
      <body name="front_left_knuckle" pos="2.5 0.8 0">
        <!-- no geom of its own: the inertial keeps it from being a massless moving body -->
        <inertial pos="0 0 0" mass="5" diaginertia="0.05 0.05 0.05"/>
        <joint name="steer_left" class="steer"/>
        <body name="front_left_wheel">
          <joint name="front_left_spin" class="spin"/>
          <geom name="front_left_tyre" class="tyre"/>
          <geom class="visual" type="cylinder" size="0.2 0.115" zaxis="0 1 0" material="hub"/>
        </body>
      </body>
      <body name="front_right_knuckle" pos="2.5 -0.8 0">
        <!-- no geom of its own: the inertial keeps it from being a massless moving body -->
        <inertial pos="0 0 0" mass="5" diaginertia="0.05 0.05 0.05"/>
        <joint name="steer_right" class="steer"/>
        <body name="front_right_wheel">
          <joint name="front_right_spin" class="spin"/>
          <geom name="front_right_tyre" class="tyre"/>
          <geom class="visual" type="cylinder" size="0.2 0.115" zaxis="0 1 0" material="hub"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- Steering servos: position control of each knuckle, stiff like power steering. The tyre's
         cylinder contact scrubs (≈ 200 N m about the kingpin in a steady turn); kp 30000 N m/rad holds
         the angle within ≈ 0.007 rad against it (kp 5000 lost 25% of a 0.15 rad command). kv 600 damps
         the knuckle + wheel + armature (≈ 2.6 kg m² about z) near critically; ω_n·h ≈ 0.5 stays stable. -->
    <position name="steer_left" joint="steer_left" kp="30000" kv="600" ctrlrange="-0.65 0.65" forcerange="-5000 5000"/>
    <position name="steer_right" joint="steer_right" kp="30000" kv="600" ctrlrange="-0.65 0.65" forcerange="-5000 5000"/>
    <!-- Rear-wheel drive: velocity servos on the wheel spin (ctrl = target wheel speed, rad/s).
         kv 1000 N m s/rad tracks a 2 m/s² ramp within ~0.2 m/s; the torque limit of 1200 N m per
         wheel is about the traction limit of a rear wheel (μ·m·g/4·r ≈ 1.0 · 1290 kg · 9.81 / 4 · 0.33 ≈ 1050 N m). -->
    <velocity name="drive_rear_left" joint="rear_left_spin" kv="1000" ctrlrange="-100 100" forcerange="-1200 1200"/>
    <velocity name="drive_rear_right" joint="rear_right_spin" kv="1000" ctrlrange="-100 100" forcerange="-1200 1200"/>
  </actuator>
</mujoco>
