<!--
  PUBA proxy agent: a human upper body with the pelvis fixed to the world.

  Frame: z up, the person faces -y (towards the canonical camera), the person's left is +x.
  Segment lengths follow the typical Human3.6M skeleton (mm: pelvis-spine 233.5,
  spine-thorax 257.1, thorax-nose 121.1, nose-head 115.0, thorax-shoulder 151.0,
  upper arm 278.9, forearm 251.7, pelvis-hip 132.9). Masses are Winter's segment fractions of
  a 70 kg body (thorax+abdomen 0.355, head+neck 0.081, upper arm 0.028, forearm 0.016,
  hand 0.006). The timestep equals the 50 FPS data rate so that discrete inverse dynamics is
  exact. Joint ranges are the human range of motion. MuJoCo limits are soft and a 20 ms step
  can overshoot them, so puba_env.simulation also projects every step back into the range.
  The waist and neck carry passive spring stiffness (about 1.5 times the gravity torque per
  radian of the segments above them), so that with zero torque the person slumps a little but
  stays upright while the arms fall under gravity, as a relaxed person would.
  Sign conventions: positive flexion bends forward, positive lateral bends or turns towards
  the person's left, positive shoulder abduction raises the arm sideways, positive shoulder
  rotation is internal rotation.
-->
<mujoco model="puba_upper_body">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.02" integrator="Euler">
    <flag contact="disable"/>
  </option>

  <default>
    <joint type="hinge" limited="true" armature="0.1" damping="1.5"
           solreflimit="0.04 1" solimplimit="0.95 0.99 0.001"/>
    <geom type="capsule" contype="0" conaffinity="0" rgba="0.8 0.6 0.5 1"/>
    <site size="0.015" rgba="1 0 0 1"/>
    <motor ctrlrange="-1 1" ctrllimited="true"/>
  </default>

  <worldbody>
    <light pos="0 -2 3" dir="0 0.5 -1"/>
    <camera name="canonical" mode="fixed" pos="0 -4 1.3" xyaxes="1 0 0 0 0 1" fovy="31"/>
    <body name="pelvis" pos="0 0 1">
      <geom name="pelvis" type="capsule" fromto="-0.1329 0 0 0.1329 0 0" size="0.06" mass="10"/>
      <site name="hip" pos="0 0 0"/>
      <site name="r_hip" pos="-0.1329 0 0"/>
      <site name="l_hip" pos="0.1329 0 0"/>
      <body name="torso" pos="0 0 0">
        <joint name="waist_flex" stiffness="200" axis="1 0 0" range="-30 70" damping="5" armature="0.2"/>
        <joint name="waist_lateral" stiffness="200" axis="0 1 0" range="-35 35" damping="5" armature="0.2"/>
        <joint name="waist_twist" stiffness="60" axis="0 0 1" range="-45 45" damping="5" armature="0.2"/>
        <geom name="torso" fromto="0 0 0.06 0 0 0.43" size="0.12" mass="24.85"/>
        <site name="spine" pos="0 0 0.2335"/>
        <site name="thorax" pos="0 0 0.4906"/>
        <body name="head" pos="0 0 0.4906">
          <joint name="neck_flex" stiffness="10" axis="1 0 0" range="-60 50" damping="1" armature="0.05"/>
          <joint name="neck_lateral" stiffness="10" axis="0 1 0" range="-40 40" damping="1" armature="0.05"/>
          <joint name="neck_yaw" stiffness="5" axis="0 0 1" range="-70 70" damping="1" armature="0.05"/>
          <geom name="neck" fromto="0 0 0 0 -0.01 0.08" size="0.05" mass="1.2"/>
          <geom name="head" type="sphere" pos="0 -0.02 0.14" size="0.1" mass="4.47"/>
          <site name="nose" pos="0 -0.07 0.098"/>
          <site name="head" pos="0 -0.02 0.202"/>
        </body>
        <body name="l_upper_arm" pos="0.151 0 0.4906">
          <joint name="l_shoulder_flex" axis="-1 0 0" range="-60 180"/>
          <joint name="l_shoulder_abd" axis="0 -1 0" range="-40 180"/>
          <joint name="l_shoulder_rot" axis="0 0 -1" range="-90 70"/>
          <geom name="l_upper_arm" fromto="0 0 0 0 0 -0.2789" size="0.045" mass="1.96"/>
          <site name="l_shoulder" pos="0 0 0"/>
          <body name="l_forearm" pos="0 0 -0.2789">
            <joint name="l_elbow" axis="-1 0 0" range="0 150" damping="0.5" armature="0.05"/>
            <geom name="l_forearm" fromto="0 0 0 0 0 -0.2517" size="0.035" mass="1.12"/>
            <geom name="l_hand" type="sphere" pos="0 0 -0.31" size="0.045" mass="0.42"/>
            <site name="l_elbow" pos="0 0 0"/>
            <site name="l_wrist" pos="0 0 -0.2517"/>
          </body>
        </body>
        <body name="r_upper_arm" pos="-0.151 0 0.4906">
          <joint name="r_shoulder_flex" axis="-1 0 0" range="-60 180"/>
          <joint name="r_shoulder_abd" axis="0 1 0" range="-40 180"/>
          <joint name="r_shoulder_rot" axis="0 0 1" range="-90 70"/>
          <geom name="r_upper_arm" fromto="0 0 0 0 0 -0.2789" size="0.045" mass="1.96"/>
          <site name="r_shoulder" pos="0 0 0"/>
          <body name="r_forearm" pos="0 0 -0.2789">
            <joint name="r_elbow" axis="-1 0 0" range="0 150" damping="0.5" armature="0.05"/>
            <geom name="r_forearm" fromto="0 0 0 0 0 -0.2517" size="0.035" mass="1.12"/>
            <geom name="r_hand" type="sphere" pos="0 0 -0.31" size="0.045" mass="0.42"/>
            <site name="r_elbow" pos="0 0 0"/>
            <site name="r_wrist" pos="0 0 -0.2517"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="waist_flex" joint="waist_flex" gear="300"/>
    <motor name="waist_lateral" joint="waist_lateral" gear="300"/>
    <motor name="waist_twist" joint="waist_twist" gear="100"/>
    <motor name="neck_flex" joint="neck_flex" gear="20"/>
    <motor name="neck_lateral" joint="neck_lateral" gear="20"/>
    <motor name="neck_yaw" joint="neck_yaw" gear="15"/>
    <motor name="l_shoulder_flex" joint="l_shoulder_flex" gear="40"/>
    <motor name="l_shoulder_abd" joint="l_shoulder_abd" gear="40"/>
    <motor name="l_shoulder_rot" joint="l_shoulder_rot" gear="20"/>
    <motor name="l_elbow" joint="l_elbow" gear="25"/>
    <motor name="r_shoulder_flex" joint="r_shoulder_flex" gear="40"/>
    <motor name="r_shoulder_abd" joint="r_shoulder_abd" gear="40"/>
    <motor name="r_shoulder_rot" joint="r_shoulder_rot" gear="20"/>
    <motor name="r_elbow" joint="r_elbow" gear="25"/>
  </actuator>
</mujoco>
