<!--
  One swordfighter: the DeepMind Control Suite humanoid's bodies and its 21-joint layout
  (abdomen z/y/x, each hip x/z/y, knee, ankle y/x, shoulder 1/2, elbow), a blade fixed to the
  right hand, a shield fixed to the left forearm, and a head camera looking forward (+x).

  Actuation: position servos. An action in [-1, 1] is mapped affinely onto the joint's range and
  the servo drives the joint there (kp, damping kv), its torque clipped to forcerange. Servos are
  far easier to learn than raw torques: the zero action is a stable neutral pose, and exploration
  noise moves limbs instead of making them flail.

  Assembled twice (prefixes red/ and blue/) into one scene by arena/physics.py, which also sets
  the collision bits (no self-collision; fighters collide with each other and the floor).
  Units: metres, kilograms, radians in code (degrees here), newton-metres.
-->
<mujoco model="fighter">
  <compiler angle="degree"/>

  <default>
    <joint limited="true" damping="2" armature="0.02" stiffness="0"/>
    <geom type="capsule" condim="3" friction="0.7" density="1000" margin="0.001"/>
    <position ctrllimited="true" forcelimited="true"/>
    <default class="big_joint">
      <joint damping="5" armature="0.02"/>
    </default>
    <default class="ankle">
      <joint damping="2" armature="0.01"/>
    </default>
  </default>

  <worldbody>
    <body name="torso" pos="0 0 1.28">
      <freejoint name="root"/>
      <site name="torso_site" size=".01"/>
      <geom name="torso" fromto="0 -.07 0 0 .07 0" size=".07" rgba=".75 .45 .4 1"/>
      <geom name="upper_waist" fromto="-.01 -.06 -.12 -.01 .06 -.12" size=".06" rgba=".75 .45 .4 1"/>
      <body name="head" pos="0 0 .19">
        <geom name="head" type="sphere" size=".09" rgba=".85 .55 .5 1"/>
        <!-- looks along +x, slightly down; 90 degree vertical field of view -->
        <camera name="head_cam" pos=".095 0 0" xyaxes="0 -1 0 .1 0 1" fovy="90"/>
      </body>
      <body name="lower_waist" pos="-.01 0 -.26">
        <geom name="lower_waist" fromto="0 -.06 0 0 .06 0" size=".06" rgba=".75 .45 .4 1"/>
        <joint name="abdomen_z" pos="0 0 .065" axis="0 0 1" range="-45 45" class="big_joint"/>
        <joint name="abdomen_y" pos="0 0 .065" axis="0 1 0" range="-75 30" class="big_joint"/>
        <body name="pelvis" pos="0 0 -.165">
          <joint name="abdomen_x" pos="0 0 .1" axis="1 0 0" range="-35 35" class="big_joint"/>
          <geom name="butt" fromto="-.02 -.07 0 -.02 .07 0" size=".09" rgba=".75 .45 .4 1"/>
          <body name="right_thigh" pos="0 -.1 -.04">
            <joint name="right_hip_x" axis="1 0 0" range="-25 5" class="big_joint"/>
            <joint name="right_hip_z" axis="0 0 1" range="-60 35" class="big_joint"/>
            <joint name="right_hip_y" axis="0 1 0" range="-110 20" class="big_joint"/>
            <geom name="right_thigh" fromto="0 0 0 0 .01 -.34" size=".06" rgba=".7 .42 .38 1"/>
            <body name="right_shin" pos="0 .01 -.403">
              <joint name="right_knee" pos="0 0 .02" axis="0 -1 0" range="-160 2"/>
              <geom name="right_shin" fromto="0 0 0 0 0 -.3" size=".049" rgba=".7 .42 .38 1"/>
              <body name="right_foot" pos="0 0 -.39">
                <joint name="right_ankle_y" pos="0 0 .08" axis="0 1 0" range="-50 50" class="ankle"/>
                <joint name="right_ankle_x" pos="0 0 .04" axis="1 0 .5" range="-50 50" class="ankle"/>
                <geom name="right_right_foot" fromto="-.07 -.02 0 .14 -.04 0" size=".027" rgba=".6 .35 .3 1"/>
                <geom name="left_right_foot" fromto="-.07 0 0 .14 .02 0" size=".027" rgba=".6 .35 .3 1"/>
              </body>
            </body>
          </body>
          <body name="left_thigh" pos="0 .1 -.04">
            <joint name="left_hip_x" axis="-1 0 0" range="-25 5" class="big_joint"/>
            <joint name="left_hip_z" axis="0 0 -1" range="-60 35" class="big_joint"/>
            <joint name="left_hip_y" axis="0 1 0" range="-110 20" class="big_joint"/>
            <geom name="left_thigh" fromto="0 0 0 0 -.01 -.34" size=".06" rgba=".7 .42 .38 1"/>
            <body name="left_shin" pos="0 -.01 -.403">
              <joint name="left_knee" pos="0 0 .02" axis="0 -1 0" range="-160 2"/>
              <geom name="left_shin" fromto="0 0 0 0 0 -.3" size=".049" rgba=".7 .42 .38 1"/>
              <body name="left_foot" pos="0 0 -.39">
                <joint name="left_ankle_y" pos="0 0 .08" axis="0 1 0" range="-50 50" class="ankle"/>
                <joint name="left_ankle_x" pos="0 0 .04" axis="1 0 .5" range="-50 50" class="ankle"/>
                <geom name="left_left_foot" fromto="-.07 .02 0 .14 .04 0" size=".027" rgba=".6 .35 .3 1"/>
                <geom name="right_left_foot" fromto="-.07 0 0 .14 -.02 0" size=".027" rgba=".6 .35 .3 1"/>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="right_upper_arm" pos="0 -.17 .06">
        <joint name="right_shoulder1" axis="2 1 1" range="-85 60"/>
        <joint name="right_shoulder2" axis="0 -1 1" range="-85 60"/>
        <geom name="right_upper_arm" fromto="0 0 0 .16 -.16 -.16" size=".04" rgba=".7 .42 .38 1"/>
        <body name="right_lower_arm" pos=".18 -.18 -.18">
          <joint name="right_elbow" axis="0 -1 1" range="-90 50"/>
          <geom name="right_lower_arm" fromto=".01 .01 .01 .17 .17 .17" size=".031" rgba=".7 .42 .38 1"/>
          <body name="right_hand" pos=".18 .18 .18">
            <geom name="right_hand" type="sphere" size=".04" rgba=".6 .35 .3 1"/>
            <!-- the sword: a 0.75 m blade held forward and up, a little cross-guard -->
            <geom name="guard" type="box" pos=".05 0 .02" size=".01 .06 .01" density="500" rgba=".45 .4 .3 1"/>
            <geom name="sword" fromto=".06 0 .025 .78 0 .25" size=".018" density="400" rgba=".85 .87 .9 1"/>
            <site name="sword_tip" pos=".78 0 .25" size=".01"/>
          </body>
        </body>
      </body>
      <body name="left_upper_arm" pos="0 .17 .06">
        <joint name="left_shoulder1" axis="2 -1 1" range="-60 85"/>
        <joint name="left_shoulder2" axis="0 1 1" range="-60 85"/>
        <geom name="left_upper_arm" fromto="0 0 0 .16 .16 -.16" size=".04" rgba=".7 .42 .38 1"/>
        <body name="left_lower_arm" pos=".18 .18 -.18">
          <joint name="left_elbow" axis="0 -1 -1" range="-90 50"/>
          <geom name="left_lower_arm" fromto=".01 -.01 .01 .17 -.17 .17" size=".031" rgba=".7 .42 .38 1"/>
          <!-- the shield: a plate held in front of the left fist, facing forward -->
          <geom name="shield" type="box" pos=".24 -.12 .0" size=".012 .15 .18" density="250" rgba=".8 .65 .2 1"/>
          <body name="left_hand" pos=".18 -.18 .18">
            <geom name="left_hand" type="sphere" size=".04" rgba=".6 .35 .3 1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- kp: stiffness (N m / rad); kv: damping (N m s / rad); forcerange: the torque limit.
       ctrlrange is set to each joint's range by arena/physics.py. -->
  <actuator>
    <position name="abdomen_z" joint="abdomen_z" kp="360" kv="12" forcerange="-120 120"/>
    <position name="abdomen_y" joint="abdomen_y" kp="480" kv="16" forcerange="-160 160"/>
    <position name="abdomen_x" joint="abdomen_x" kp="360" kv="12" forcerange="-120 120"/>
    <position name="right_hip_x" joint="right_hip_x" kp="480" kv="16" forcerange="-160 160"/>
    <position name="right_hip_z" joint="right_hip_z" kp="360" kv="12" forcerange="-120 120"/>
    <position name="right_hip_y" joint="right_hip_y" kp="900" kv="24" forcerange="-360 360"/>
    <position name="right_knee" joint="right_knee" kp="720" kv="20" forcerange="-240 240"/>
    <position name="right_ankle_y" joint="right_ankle_y" kp="900" kv="20" forcerange="-240 240"/>
    <position name="right_ankle_x" joint="right_ankle_x" kp="600" kv="16" forcerange="-160 160"/>
    <position name="left_hip_x" joint="left_hip_x" kp="480" kv="16" forcerange="-160 160"/>
    <position name="left_hip_z" joint="left_hip_z" kp="360" kv="12" forcerange="-120 120"/>
    <position name="left_hip_y" joint="left_hip_y" kp="900" kv="24" forcerange="-360 360"/>
    <position name="left_knee" joint="left_knee" kp="720" kv="20" forcerange="-240 240"/>
    <position name="left_ankle_y" joint="left_ankle_y" kp="900" kv="20" forcerange="-240 240"/>
    <position name="left_ankle_x" joint="left_ankle_x" kp="600" kv="16" forcerange="-160 160"/>
    <position name="right_shoulder1" joint="right_shoulder1" kp="180" kv="6" forcerange="-80 80"/>
    <position name="right_shoulder2" joint="right_shoulder2" kp="180" kv="6" forcerange="-80 80"/>
    <position name="right_elbow" joint="right_elbow" kp="150" kv="5" forcerange="-80 80"/>
    <position name="left_shoulder1" joint="left_shoulder1" kp="180" kv="6" forcerange="-80 80"/>
    <position name="left_shoulder2" joint="left_shoulder2" kp="180" kv="6" forcerange="-80 80"/>
    <position name="left_elbow" joint="left_elbow" kp="150" kv="5" forcerange="-80 80"/>
  </actuator>
</mujoco>
