<!--
  One differential-drive robot for the sjrl physics suite (MuJoCo Menagerie conventions:
  primitive geoms only, default classes, visual geoms in group 2 without contacts or mass,
  collision geoms in group 3, explicit inertials).

  Frame: the chassis origin sits on the wheel axle, wheel_radius above the floor; +x is
  forward, +y is left, so yaw 0 faces East in the suite's physical frame.

  Contact bits (contype / conaffinity), shared with physics/robot.py:
    1  chassis   robot-robot and robot-obstacle contacts   (contype 1, conaffinity 1)
    2  obstacle  boxes of blocked cells, added by the scene (contype 2, conaffinity 1)
    4  ground    floor plane                                (contype 4, conaffinity 0)
       wheels and casters touch only the ground             (contype 0, conaffinity 4)
  so obstacles never collide with each other, the chassis never touches the floor and the
  wheels never touch another robot (the chassis cylinder covers them).

  Loads on its own (this file has a floor); physics/robot.py attaches the body "chassis"
  under prefixes r{i}/ and leaves the floor and option here behind.
-->
<mujoco model="diffbot">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.002" integrator="implicitfast"/>

  <default>
    <default class="diffbot">
      <default class="visual">
        <geom group="2" contype="0" conaffinity="0" density="0"/>
      </default>
      <default class="collision">
        <geom group="3" density="0"/>
        <default class="chassis_collision">
          <geom type="cylinder" contype="1" conaffinity="1" condim="3" friction="0.3"/>
        </default>
        <default class="wheel_collision">
          <geom type="cylinder" contype="0" conaffinity="4" condim="3" friction="1.0"/>
        </default>
        <!-- Higher priority so that the caster's condim 1 (frictionless) wins over the
             floor's condim 3. -->
        <default class="caster_collision">
          <geom type="sphere" contype="0" conaffinity="4" condim="1" priority="1"/>
        </default>
      </default>
      <default class="wheel">
        <joint type="hinge" axis="0 1 0" damping="0.0" armature="0.0001"/>
        <!-- kv [N m s/rad]: with the robot's mass reflected onto the wheels (about
             0.013 kg m^2 per wheel) the speed servo settles with a time constant near
             10 ms. forcerange: 1 N m per wheel, 20 N of traction, 4 m/s^2 for the robot. -->
        <velocity kv="1.3" forcerange="-1 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.05" contype="4" conaffinity="0"
          rgba="0.8 0.8 0.8 1"/>
    <light name="top" pos="0 0 3" dir="0 0 -1"/>

    <body name="chassis" pos="0 0 0.05" childclass="diffbot">
      <freejoint name="root"/>
      <!-- Solid cylinder r 0.3 m, h 0.2 m, 9 kg (batteries and drive low down). -->
      <inertial pos="0 0 0.1" mass="9" diaginertia="0.2325 0.2325 0.405"/>
      <site name="base" pos="0 0 0" size="0.01" group="4"/>
      <geom name="chassis_visual" class="visual" type="cylinder" size="0.3 0.1"
            pos="0 0 0.1" rgba="0.2 0.45 0.8 1"/>
      <!-- A nose marks the heading. -->
      <geom name="nose_visual" class="visual" type="box" size="0.05 0.03 0.01"
            pos="0.22 0 0.205" rgba="0.95 0.85 0.2 1"/>
      <geom name="chassis_collision" class="chassis_collision" size="0.3 0.1" pos="0 0 0.1"/>

      <geom name="caster_front_visual" class="visual" type="sphere" size="0.025"
            pos="0.2 0 -0.025" rgba="0.3 0.3 0.3 1"/>
      <geom name="caster_front" class="caster_collision" size="0.025" pos="0.2 0 -0.025"/>
      <geom name="caster_back_visual" class="visual" type="sphere" size="0.025"
            pos="-0.2 0 -0.025" rgba="0.3 0.3 0.3 1"/>
      <geom name="caster_back" class="caster_collision" size="0.025" pos="-0.2 0 -0.025"/>

      <body name="left_wheel" pos="0 0.2 0">
        <joint name="left_wheel" class="wheel"/>
        <!-- Solid disc r 0.05 m, w 0.02 m, 0.5 kg; the disc axis is the local y axis. -->
        <inertial pos="0 0 0" mass="0.5" diaginertia="0.00033 0.000625 0.00033"/>
        <geom name="left_wheel_visual" class="visual" type="cylinder" size="0.05 0.01"
              zaxis="0 1 0" rgba="0.1 0.1 0.1 1"/>
        <geom name="left_wheel" class="wheel_collision" size="0.05 0.01" zaxis="0 1 0"/>
      </body>
      <body name="right_wheel" pos="0 -0.2 0">
        <joint name="right_wheel" class="wheel"/>
        <inertial pos="0 0 0" mass="0.5" diaginertia="0.00033 0.000625 0.00033"/>
        <geom name="right_wheel_visual" class="visual" type="cylinder" size="0.05 0.01"
              zaxis="0 1 0" rgba="0.1 0.1 0.1 1"/>
        <geom name="right_wheel" class="wheel_collision" size="0.05 0.01" zaxis="0 1 0"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <velocity name="left_wheel" joint="left_wheel" class="wheel"/>
    <velocity name="right_wheel" joint="right_wheel" class="wheel"/>
  </actuator>
</mujoco>
