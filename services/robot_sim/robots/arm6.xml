<!-- arm6: a 6-DOF articulated arm of UR5e-like size (upper arm 0.425 m, forearm 0.392 m,
     ~0.85 m reach) with a spherical wrist and a two-finger gripper.
     Convention (see README.md): joints j1..j6 with ranges, one position actuator per joint
     named after it, body "gripper" (root of the gripper geometry), sites "ee" and "grasp"
     inside it. Zero pose: arm straight up, gripper pointing up. -->
<mujoco model="arm6">
  <compiler angle="radian"/>
  <default>
    <joint damping="0.5" limited="true"/>
    <geom contype="0" conaffinity="0" density="1000"/>
    <default class="link">
      <geom rgba="0.78 0.80 0.83 1"/>
    </default>
    <default class="joint_cap">
      <geom rgba="0.20 0.32 0.55 1"/>
    </default>
  </default>

  <worldbody>
    <!-- the root body pose is where the robot stands in the scene (origin: workspace centre on the
         table top, z up, main camera on -y): 0.5 m behind the workspace, facing it -->
    <body name="base" pos="0 0.5 0" quat="0.7071068 0 0 -0.7071068">
      <geom class="joint_cap" type="cylinder" size="0.075 0.045" pos="0 0 0.045"/>
      <body name="shoulder" pos="0 0 0.163">
        <joint name="j1" type="hinge" axis="0 0 1" range="-3.1416 3.1416" armature="2.0"/>
        <geom class="link" type="cylinder" size="0.06 0.07" pos="0 0 -0.05"/>
        <geom class="joint_cap" type="cylinder" size="0.062 0.07" pos="0 0.07 0" zaxis="0 1 0"/>
        <body name="upper_arm" pos="0 0.135 0">
          <joint name="j2" type="hinge" axis="0 1 0" range="-2.6 2.6" armature="2.0"/>
          <geom class="link" type="capsule" fromto="0 0 0 0 0 0.425" size="0.052"/>
          <geom class="joint_cap" type="cylinder" size="0.055 0.065" pos="0 -0.06 0.425" zaxis="0 1 0"/>
          <body name="forearm" pos="0 -0.12 0.425">
            <joint name="j3" type="hinge" axis="0 1 0" range="-2.8 2.8" armature="1.5"/>
            <geom class="link" type="capsule" fromto="0 0 0 0 0 0.392" size="0.042"/>
            <body name="wrist1" pos="0 0 0.392">
              <joint name="j4" type="hinge" axis="0 0 1" range="-3.1416 3.1416" armature="0.2"/>
              <geom class="joint_cap" type="cylinder" size="0.045 0.025" pos="0 0 0.02"/>
              <body name="wrist2" pos="0 0 0.05">
                <joint name="j5" type="hinge" axis="0 1 0" range="-2.6 2.6" armature="0.2"/>
                <geom class="joint_cap" type="cylinder" size="0.045 0.045" zaxis="0 1 0"/>
                <body name="wrist3" pos="0 0 0.07">
                  <joint name="j6" type="hinge" axis="0 0 1" range="-3.1416 3.1416" armature="0.1"/>
                  <geom class="link" type="cylinder" size="0.04 0.02" pos="0 0 0.0"/>
                  <!-- flipped so the gripper's -z (its approach) points out of the wrist -->
                  <body name="gripper" pos="0 0 0.03" quat="0 1 0 0">
                    <geom type="cylinder" size="0.032 0.008" pos="0 0 0.0" rgba="0.15 0.15 0.16 1"/>
                    <geom type="box" size="0.05 0.022 0.016" pos="0 0 -0.022" rgba="0.22 0.22 0.24 1"/>
                    <geom type="box" size="0.04 0.012 0.004" pos="0 0 -0.041" rgba="0.55 0.56 0.58 1"/>
                    <geom name="finger_l" type="box" size="0.006 0.013 0.03" pos="-0.022 0 -0.072" rgba="0.70 0.71 0.73 1"/>
                    <geom name="finger_r" type="box" size="0.006 0.013 0.03" pos="0.022 0 -0.072" rgba="0.70 0.71 0.73 1"/>
                    <site name="ee" pos="0 0 -0.102" size="0.004" rgba="1 1 0 0"/>
                    <site name="grasp" pos="0 0 -0.08" size="0.004" rgba="0 1 1 0"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <!-- gripper pointing down about 10 cm above the workspace centre; fingers along world x; seed of IK -->
    <key name="home" qpos="0 0.377 1.876 0 0.888 1.5708"/>
  </keyframe>

  <actuator>
    <position name="j1" joint="j1" kp="600" kv="110" ctrlrange="-3.1416 3.1416"/>
    <position name="j2" joint="j2" kp="600" kv="110" ctrlrange="-2.6 2.6"/>
    <position name="j3" joint="j3" kp="400" kv="60" ctrlrange="-2.8 2.8"/>
    <position name="j4" joint="j4" kp="40" kv="6" ctrlrange="-3.1416 3.1416"/>
    <position name="j5" joint="j5" kp="40" kv="6" ctrlrange="-2.6 2.6"/>
    <position name="j6" joint="j6" kp="20" kv="3" ctrlrange="-3.1416 3.1416"/>
  </actuator>
</mujoco>
