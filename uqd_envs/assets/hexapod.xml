<!--
  Hexapod for uqdbench (docs/methodology.md: Hexapod geometry), written for this project; MIT licensed with it.

  A box base (5 kg) and six legs of three 1 kg links each: a coxa turned by a vertical hip joint,
  a femur and a tibia turned by two horizontal joints whose axis (the local y axis of the leg) is
  perpendicular to the leg. A positive angle of either horizontal joint turns its link downwards,
  so the tibia stays vertical when the third joint is minus the second. At zero angles coxa and
  femur are horizontal and the tibia points down; the base centre then stands 0.136 m high.
  Position actuators (kp 200 N m / rad) hold the joints; their control ranges are the joint
  ranges (hip +-22.5 deg, the others +-45 deg). Only the feet and the base touch the floor.
  Timestep 0.004 s; a control step of 0.02 s is 5 physics steps.
-->
<mujoco model="uqd_hexapod">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.004" iterations="4" ls_iterations="8">
    <flag eulerdamp="disable"/>
  </option>
  <custom>
    <!-- parameters of Brax's spring and positional pipelines -->
    <numeric data="0.0 0.0 0.136 1.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0" name="init_qpos"/>
    <numeric data="5000" name="constraint_limit_stiffness"/>
    <numeric data="4000" name="constraint_stiffness"/>
    <numeric data="10" name="constraint_ang_damping"/>
    <numeric data="20" name="constraint_vel_damping"/>
    <numeric data="0.5" name="joint_scale_pos"/>
    <numeric data="0.2" name="joint_scale_ang"/>
    <numeric data="0.0" name="ang_damping"/>
    <numeric data="1" name="spring_mass_scale"/>
    <numeric data="1" name="spring_inertia_scale"/>
    <numeric data="15" name="solver_maxls"/>
  </custom>
  <default>
    <joint type="hinge" axis="0 1 0" armature="0.02" damping="1" limited="true"/>
    <geom contype="0" conaffinity="0" condim="3" friction="1 0.5 0.5" rgba="0.35 0.4 0.5 1"/>
    <position kp="200" inheritrange="1"/>
    <default class="hip">
      <joint axis="0 0 1" range="-22.5 22.5"/>
    </default>
    <default class="lift">
      <joint range="-45 45"/>
    </default>
    <default class="link">
      <geom mass="1"/>
    </default>
    <default class="foot">
      <geom contype="1" mass="0" rgba="0.2 0.2 0.2 1"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.1 0.2 0.3" rgb2="0.2 0.3 0.4" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="16 16" reflectance="0.1"/>
  </asset>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="20 20 0.1" conaffinity="1" material="grid"/>
    <body name="base_link" pos="0 0 0.136">
      <camera name="track" mode="trackcom" pos="0 -1.2 0.6" xyaxes="1 0 0 0 0.45 0.9"/>
      <freejoint name="root"/>
      <geom name="base" type="box" size="0.114 0.0905 0.021" mass="5" contype="1" rgba="0.6 0.5 0.3 1"/>
      <body name="leg_0_1" pos="0.093 -0.053 0" euler="0 0 -45.0">
        <joint name="hip_0" class="hip"/>
        <geom name="coxa_0" class="link" type="box" size="0.0305 0.0205 0.0205" pos="0.028 0 0"/>
        <body name="leg_0_2" pos="0.056 0 0">
          <joint name="knee_0" class="lift"/>
          <geom name="femur_0" class="link" type="box" size="0.07 0.0212 0.01425" pos="0.0405 0 0"/>
          <body name="leg_0_3" pos="0.081 0 0">
            <joint name="ankle_0" class="lift"/>
            <geom name="tibia_0" class="link" type="box" size="0.013 0.013 0.059" pos="0.039 0 -0.05195"/>
            <geom name="foot_0" class="foot" type="sphere" size="0.025" pos="0.039 0 -0.11095"/>
          </body>
        </body>
      </body>
      <body name="leg_1_1" pos="0.0 -0.075 0" euler="0 0 -90.0">
        <joint name="hip_1" class="hip"/>
        <geom name="coxa_1" class="link" type="box" size="0.0305 0.0205 0.0205" pos="0.028 0 0"/>
        <body name="leg_1_2" pos="0.056 0 0">
          <joint name="knee_1" class="lift"/>
          <geom name="femur_1" class="link" type="box" size="0.07 0.0212 0.01425" pos="0.0405 0 0"/>
          <body name="leg_1_3" pos="0.081 0 0">
            <joint name="ankle_1" class="lift"/>
            <geom name="tibia_1" class="link" type="box" size="0.013 0.013 0.059" pos="0.039 0 -0.05195"/>
            <geom name="foot_1" class="foot" type="sphere" size="0.025" pos="0.039 0 -0.11095"/>
          </body>
        </body>
      </body>
      <body name="leg_2_1" pos="-0.093 -0.053 0" euler="0 0 -135.0">
        <joint name="hip_2" class="hip"/>
        <geom name="coxa_2" class="link" type="box" size="0.0305 0.0205 0.0205" pos="0.028 0 0"/>
        <body name="leg_2_2" pos="0.056 0 0">
          <joint name="knee_2" class="lift"/>
          <geom name="femur_2" class="link" type="box" size="0.07 0.0212 0.01425" pos="0.0405 0 0"/>
          <body name="leg_2_3" pos="0.081 0 0">
            <joint name="ankle_2" class="lift"/>
            <geom name="tibia_2" class="link" type="box" size="0.013 0.013 0.059" pos="0.039 0 -0.05195"/>
            <geom name="foot_2" class="foot" type="sphere" size="0.025" pos="0.039 0 -0.11095"/>
          </body>
        </body>
      </body>
      <body name="leg_3_1" pos="-0.093 0.053 0" euler="0 0 134.74">
        <joint name="hip_3" class="hip"/>
        <geom name="coxa_3" class="link" type="box" size="0.0305 0.0205 0.0205" pos="0.028 0 0"/>
        <body name="leg_3_2" pos="0.056 0 0">
          <joint name="knee_3" class="lift"/>
          <geom name="femur_3" class="link" type="box" size="0.07 0.0212 0.01425" pos="0.0405 0 0"/>
          <body name="leg_3_3" pos="0.081 0 0">
            <joint name="ankle_3" class="lift"/>
            <geom name="tibia_3" class="link" type="box" size="0.013 0.013 0.059" pos="0.039 0 -0.05195"/>
            <geom name="foot_3" class="foot" type="sphere" size="0.025" pos="0.039 0 -0.11095"/>
          </body>
        </body>
      </body>
      <body name="leg_4_1" pos="0.0 0.075 0" euler="0 0 90.0">
        <joint name="hip_4" class="hip"/>
        <geom name="coxa_4" class="link" type="box" size="0.0305 0.0205 0.0205" pos="0.028 0 0"/>
        <body name="leg_4_2" pos="0.056 0 0">
          <joint name="knee_4" class="lift"/>
          <geom name="femur_4" class="link" type="box" size="0.07 0.0212 0.01425" pos="0.0405 0 0"/>
          <body name="leg_4_3" pos="0.081 0 0">
            <joint name="ankle_4" class="lift"/>
            <geom name="tibia_4" class="link" type="box" size="0.013 0.013 0.059" pos="0.039 0 -0.05195"/>
            <geom name="foot_4" class="foot" type="sphere" size="0.025" pos="0.039 0 -0.11095"/>
          </body>
        </body>
      </body>
      <body name="leg_5_1" pos="0.093 0.053 0" euler="0 0 45.0">
        <joint name="hip_5" class="hip"/>
        <geom name="coxa_5" class="link" type="box" size="0.0305 0.0205 0.0205" pos="0.028 0 0"/>
        <body name="leg_5_2" pos="0.056 0 0">
          <joint name="knee_5" class="lift"/>
          <geom name="femur_5" class="link" type="box" size="0.07 0.0212 0.01425" pos="0.0405 0 0"/>
          <body name="leg_5_3" pos="0.081 0 0">
            <joint name="ankle_5" class="lift"/>
            <geom name="tibia_5" class="link" type="box" size="0.013 0.013 0.059" pos="0.039 0 -0.05195"/>
            <geom name="foot_5" class="foot" type="sphere" size="0.025" pos="0.039 0 -0.11095"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="hip_0" joint="hip_0" class="hip"/>
    <position name="knee_0" joint="knee_0" class="lift"/>
    <position name="ankle_0" joint="ankle_0" class="lift"/>
    <position name="hip_1" joint="hip_1" class="hip"/>
    <position name="knee_1" joint="knee_1" class="lift"/>
    <position name="ankle_1" joint="ankle_1" class="lift"/>
    <position name="hip_2" joint="hip_2" class="hip"/>
    <position name="knee_2" joint="knee_2" class="lift"/>
    <position name="ankle_2" joint="ankle_2" class="lift"/>
    <position name="hip_3" joint="hip_3" class="hip"/>
    <position name="knee_3" joint="knee_3" class="lift"/>
    <position name="ankle_3" joint="ankle_3" class="lift"/>
    <position name="hip_4" joint="hip_4" class="hip"/>
    <position name="knee_4" joint="knee_4" class="lift"/>
    <position name="ankle_4" joint="ankle_4" class="lift"/>
    <position name="hip_5" joint="hip_5" class="hip"/>
    <position name="knee_5" joint="knee_5" class="lift"/>
    <position name="ankle_5" joint="ankle_5" class="lift"/>
  </actuator>
</mujoco>
