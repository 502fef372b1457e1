<!--
  dppo's default humanoid: an 18-joint model of the Tien Kung 2 Lite built from primitive geoms.
  Link masses, inertias (diagonal, about each link's COM), joint origins, ranges, effort limits,
  PD gains and the standing pose follow the published URDF/MJCF figures (see docs/ROBOT.md).
  Shoulder yaw is removed and its link merged into the upper arm (shoulder_roll link): combined
  mass 1.2341 kg, COM and inertia by the parallel-axis theorem.
  Effort limits are enforced twice: actuator forcerange and joint actuatorfrcrange.
  Armature (reflected rotor inertia) is not published; the values here are our assumption.
  Collision: robot geoms have contype 0 / conaffinity 1, so they touch the terrain (contype 1)
  but never each other (self-collision off, as in the reference setup).
-->
<mujoco model="tienkung18">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast"/>

  <default>
    <joint limited="true" damping="0" frictionloss="0"/>
    <geom contype="0" conaffinity="1" friction="1.0 0.005 0.0001" density="0" rgba="0.9 0.45 0.12 1"/>
    <position inheritrange="0"/>
    <default class="leg_big">
      <joint armature="0.05"/>
    </default>
    <default class="ankle">
      <joint armature="0.01"/>
    </default>
    <default class="arm">
      <joint armature="0.01"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
    <default class="foot">
      <geom type="sphere" size="0.015" friction="1.0 0.005 0.0001" rgba="0.2 0.2 0.2 1"/>
    </default>
  </default>

  <worldbody>
    <body name="pelvis" pos="0 0 0.93">
      <freejoint name="root"/>
      <site name="imu" pos="0 0 0"/>
      <inertial pos="0.0015 0.0003 0.1776" mass="27.7717" diaginertia="0.952 0.923 0.198"/>
      <geom name="pelvis" type="cylinder" size="0.085 0.055" pos="-0.02 0 -0.11" euler="1.5708 0 0"/>
      <geom name="torso" type="box" size="0.13 0.15 0.2" pos="0.005 0 0.25"/>
      <geom name="head" type="sphere" size="0.1" pos="0.01 0 0.62"/>
      <camera name="depth" pos="0.12 0 0.5" xyaxes="0 -1 0 0.7071 0 0.7071"/>

      <body name="hip_roll_l_link" pos="0 0.028 -0.0857">
        <joint name="hip_roll_l_joint" class="leg_big" axis="1 0 0" range="-0.79 0.79" actuatorfrcrange="-180 180"/>
        <inertial pos="0 0 0" mass="0.673" diaginertia="0.0010 0.0032 0.0033"/>
        <body name="hip_pitch_l_link" pos="0 0.122 -0.046">
          <joint name="hip_pitch_l_joint" class="leg_big" axis="0 1 0" range="-2.79 2.09" actuatorfrcrange="-300 300"/>
          <inertial pos="0.001 0 -0.013" mass="3.9519" diaginertia="0.0108 0.0156 0.0093"/>
          <body name="hip_yaw_l_link" pos="0 -0.00015 -0.0987">
            <joint name="hip_yaw_l_joint" class="leg_big" axis="0 0 1" range="-1.04 1.04" actuatorfrcrange="-180 180"/>
            <inertial pos="0.004 0.0065 -0.121" mass="6.6708" diaginertia="0.0496 0.0533 0.0179"/>
            <geom name="thigh_l" type="capsule" size="0.04" fromto="0 0 -0.03 0 0 -0.25"/>
            <body name="knee_pitch_l_link" pos="0 0.000107 -0.3013">
              <joint name="knee_pitch_l_joint" class="leg_big" axis="0 1 0" range="0 2.39" actuatorfrcrange="-300 300"/>
              <inertial pos="0 0.002 -0.179" mass="2.3127" diaginertia="0.0302 0.0309 0.0029"/>
              <geom name="shank_l" type="capsule" size="0.035" fromto="0 0 -0.03 0 0 -0.33"/>
              <body name="ankle_pitch_l_link" pos="0 0 -0.4">
                <joint name="ankle_pitch_l_joint" class="ankle" axis="0 1 0" range="-1.22 0.5236" actuatorfrcrange="-60 60"/>
                <inertial pos="0 0 0" mass="0.1116" diaginertia="2e-5 2e-5 2e-5"/>
                <body name="ankle_roll_l_link">
                  <joint name="ankle_roll_l_joint" class="ankle" axis="1 0 0" range="-0.4363 0.4363" actuatorfrcrange="-30 30"/>
                  <inertial pos="0.021 0 -0.033" mass="1.0174" diaginertia="0.0010 0.0061 0.0062"/>
                  <geom name="foot_l_heel_l" class="foot" pos="-0.065 0.025 -0.042"/>
                  <geom name="foot_l_heel_r" class="foot" pos="-0.065 -0.025 -0.042"/>
                  <geom name="foot_l_toe_l" class="foot" pos="0.135 0.025 -0.042"/>
                  <geom name="foot_l_toe_r" class="foot" pos="0.135 -0.025 -0.042"/>
                  <geom class="visual" type="box" size="0.14 0.056 0.02" pos="0.041 0 -0.025"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <body name="hip_roll_r_link" pos="0 -0.028 -0.0857">
        <joint name="hip_roll_r_joint" class="leg_big" axis="1 0 0" range="-0.79 0.79" actuatorfrcrange="-180 180"/>
        <inertial pos="0 0 0" mass="0.673" diaginertia="0.0010 0.0032 0.0033"/>
        <body name="hip_pitch_r_link" pos="0 -0.122 -0.046">
          <joint name="hip_pitch_r_joint" class="leg_big" axis="0 1 0" range="-2.79 2.09" actuatorfrcrange="-300 300"/>
          <inertial pos="0.001 0 -0.013" mass="3.9519" diaginertia="0.0108 0.0156 0.0093"/>
          <body name="hip_yaw_r_link" pos="0 0 -0.0987">
            <joint name="hip_yaw_r_joint" class="leg_big" axis="0 0 1" range="-1.04 1.04" actuatorfrcrange="-180 180"/>
            <inertial pos="0.004 -0.0065 -0.121" mass="6.6708" diaginertia="0.0496 0.0533 0.0179"/>
            <geom name="thigh_r" type="capsule" size="0.04" fromto="0 0 -0.03 0 0 -0.25"/>
            <body name="knee_pitch_r_link" pos="0 0.00035 -0.3013">
              <joint name="knee_pitch_r_joint" class="leg_big" axis="0 1 0" range="0 2.39" actuatorfrcrange="-300 300"/>
              <inertial pos="0 -0.002 -0.179" mass="2.3127" diaginertia="0.0302 0.0309 0.0029"/>
              <geom name="shank_r" type="capsule" size="0.035" fromto="0 0 -0.03 0 0 -0.33"/>
              <body name="ankle_pitch_r_link" pos="0 0.00075 -0.4">
                <joint name="ankle_pitch_r_joint" class="ankle" axis="0 1 0" range="-1.22 0.5236" actuatorfrcrange="-60 60"/>
                <inertial pos="0 0 0" mass="0.1116" diaginertia="2e-5 2e-5 2e-5"/>
                <body name="ankle_roll_r_link">
                  <joint name="ankle_roll_r_joint" class="ankle" axis="1 0 0" range="-0.4363 0.4363" actuatorfrcrange="-30 30"/>
                  <inertial pos="0.021 0 -0.033" mass="1.0174" diaginertia="0.0010 0.0061 0.0062"/>
                  <geom name="foot_r_heel_l" class="foot" pos="-0.065 0.025 -0.042"/>
                  <geom name="foot_r_heel_r" class="foot" pos="-0.065 -0.025 -0.042"/>
                  <geom name="foot_r_toe_l" class="foot" pos="0.135 0.025 -0.042"/>
                  <geom name="foot_r_toe_r" class="foot" pos="0.135 -0.025 -0.042"/>
                  <geom class="visual" type="box" size="0.14 0.056 0.02" pos="0.041 0 -0.025"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>

      <body name="shoulder_pitch_l_link" pos="0 0.14034 0.37677" euler="0.087266 0 0">
        <joint name="shoulder_pitch_l_joint" class="arm" axis="0 1 0" range="-2.96 2.96" actuatorfrcrange="-52.5 52.5"/>
        <inertial pos="0 0 0" mass="0.4691" diaginertia="0.0004 0.0004 0.0005"/>
        <body name="shoulder_roll_l_link" pos="0 0.073 0">
          <joint name="shoulder_roll_l_joint" class="arm" axis="1 0 0" range="-0.2618 3.4" actuatorfrcrange="-52.5 52.5"/>
          <inertial pos="0.00607 0 -0.1734" mass="1.2341" diaginertia="0.011081 0.011295 0.001415"/>
          <geom name="upper_arm_l" type="capsule" size="0.035" fromto="0 0 0 0.02 0 -0.25"/>
          <body name="elbow_pitch_l_link" pos="0.02 0 -0.28">
            <joint name="elbow_pitch_l_joint" class="arm" axis="0 1 0" range="-2.61 0.261" actuatorfrcrange="-52.5 52.5"/>
            <inertial pos="-0.019 0 -0.195" mass="0.5538" diaginertia="0.0085 0.0084 0.0005"/>
            <geom name="forearm_l" type="capsule" size="0.035" fromto="0 0 0 0 0 -0.3"/>
          </body>
        </body>
      </body>

      <body name="shoulder_pitch_r_link" pos="0 -0.14034 0.37677" euler="-0.087266 0 0">
        <joint name="shoulder_pitch_r_joint" class="arm" axis="0 1 0" range="-2.96 2.96" actuatorfrcrange="-52.5 52.5"/>
        <inertial pos="0 0 0" mass="0.4691" diaginertia="0.0004 0.0004 0.0005"/>
        <body name="shoulder_roll_r_link" pos="0 -0.073 0">
          <joint name="shoulder_roll_r_joint" class="arm" axis="1 0 0" range="-3.4 0.2618" actuatorfrcrange="-52.5 52.5"/>
          <inertial pos="0.00607 0 -0.1734" mass="1.2341" diaginertia="0.011081 0.011295 0.001415"/>
          <geom name="upper_arm_r" type="capsule" size="0.035" fromto="0 0 0 0.02 0 -0.25"/>
          <body name="elbow_pitch_r_link" pos="0.02 0 -0.28">
            <joint name="elbow_pitch_r_joint" class="arm" axis="0 1 0" range="-2.61 0.261" actuatorfrcrange="-52.5 52.5"/>
            <inertial pos="-0.019 0 -0.195" mass="0.5538" diaginertia="0.0085 0.0084 0.0005"/>
            <geom name="forearm_r" type="capsule" size="0.035" fromto="0 0 0 0 0 -0.3"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="hip_roll_l" joint="hip_roll_l_joint" kp="700" kv="10" forcerange="-180 180"/>
    <position name="hip_pitch_l" joint="hip_pitch_l_joint" kp="700" kv="10" forcerange="-300 300"/>
    <position name="hip_yaw_l" joint="hip_yaw_l_joint" kp="500" kv="5" forcerange="-180 180"/>
    <position name="knee_pitch_l" joint="knee_pitch_l_joint" kp="700" kv="10" forcerange="-300 300"/>
    <position name="ankle_pitch_l" joint="ankle_pitch_l_joint" kp="300" kv="5" forcerange="-60 60"/>
    <position name="ankle_roll_l" joint="ankle_roll_l_joint" kp="16.8" kv="1.4" forcerange="-30 30"/>
    <position name="hip_roll_r" joint="hip_roll_r_joint" kp="700" kv="10" forcerange="-180 180"/>
    <position name="hip_pitch_r" joint="hip_pitch_r_joint" kp="700" kv="10" forcerange="-300 300"/>
    <position name="hip_yaw_r" joint="hip_yaw_r_joint" kp="500" kv="5" forcerange="-180 180"/>
    <position name="knee_pitch_r" joint="knee_pitch_r_joint" kp="700" kv="10" forcerange="-300 300"/>
    <position name="ankle_pitch_r" joint="ankle_pitch_r_joint" kp="300" kv="5" forcerange="-60 60"/>
    <position name="ankle_roll_r" joint="ankle_roll_r_joint" kp="16.8" kv="1.4" forcerange="-30 30"/>
    <position name="shoulder_pitch_l" joint="shoulder_pitch_l_joint" kp="60" kv="3" forcerange="-52.5 52.5"/>
    <position name="shoulder_roll_l" joint="shoulder_roll_l_joint" kp="20" kv="1.5" forcerange="-52.5 52.5"/>
    <position name="elbow_pitch_l" joint="elbow_pitch_l_joint" kp="10" kv="1" forcerange="-52.5 52.5"/>
    <position name="shoulder_pitch_r" joint="shoulder_pitch_r_joint" kp="60" kv="3" forcerange="-52.5 52.5"/>
    <position name="shoulder_roll_r" joint="shoulder_roll_r_joint" kp="20" kv="1.5" forcerange="-52.5 52.5"/>
    <position name="elbow_pitch_r" joint="elbow_pitch_r_joint" kp="10" kv="1" forcerange="-52.5 52.5"/>
  </actuator>
</mujoco>
