<!-- gantry3: a 3-DOF Cartesian robot (bridge on two rails, carriage on the bridge, vertical ram)
     with the same two-finger gripper as arm6, always pointing down.
     Joints: j1 = y (bridge), j2 = x (carriage), j3 = z (ram), slides in metres relative to the
     robot frame: the grasp point is at (j2, j1 - 0.06, 0.477 + j3) in that frame.
     Convention: see README.md. -->
<mujoco model="gantry3">
  <compiler angle="radian"/>
  <default>
    <joint damping="5" limited="true"/>
    <geom contype="0" conaffinity="0" density="800"/>
    <default class="frame">
      <geom rgba="0.35 0.37 0.40 1"/>
    </default>
    <default class="moving">
      <geom rgba="0.85 0.55 0.15 1"/>
    </default>
  </default>

  <worldbody>
    <!-- root body pose = where the robot stands in the scene (origin: workspace centre on the table top) -->
    <body name="base" pos="0 0 0">
      <!-- posts and rails along y, at x = +-0.42 -->
      <geom class="frame" type="box" size="0.02 0.02 0.33" pos="-0.42 -0.34 0.33"/>
      <geom class="frame" type="box" size="0.02 0.02 0.33" pos="-0.42 0.34 0.33"/>
      <geom class="frame" type="box" size="0.02 0.02 0.33" pos="0.42 -0.34 0.33"/>
      <geom class="frame" type="box" size="0.02 0.02 0.33" pos="0.42 0.34 0.33"/>
      <geom class="frame" type="box" size="0.025 0.38 0.02" pos="-0.42 0 0.68"/>
      <geom class="frame" type="box" size="0.025 0.38 0.02" pos="0.42 0 0.68"/>
      <body name="bridge" pos="0 0 0.72">
        <joint name="j1" type="slide" axis="0 1 0" range="-0.3 0.3" armature="4"/>
        <geom class="moving" type="box" size="0.45 0.03 0.025" mass="4"/>
        <body name="carriage" pos="0 -0.06 0">
          <joint name="j2" type="slide" axis="1 0 0" range="-0.35 0.35" armature="2"/>
          <geom class="frame" type="box" size="0.05 0.03 0.05" mass="1.5"/>
          <body name="ram" pos="0 0 -0.16">
            <joint name="j3" type="slide" axis="0 0 1" range="-0.45 0.0" armature="2"/>
            <geom class="moving" type="box" size="0.02 0.02 0.15" pos="0 0 0.15" mass="1"/>
            <body name="gripper" pos="0 0 -0.003">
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
  </worldbody>

  <keyframe>
    <key name="home" qpos="0.06 0 -0.3"/>
  </keyframe>

  <actuator>
    <position name="j1" joint="j1" kp="3000" kv="400" ctrlrange="-0.3 0.3"/>
    <position name="j2" joint="j2" kp="2000" kv="250" ctrlrange="-0.35 0.35"/>
    <position name="j3" joint="j3" kp="2000" kv="220" ctrlrange="-0.45 0.0"/>
  </actuator>
</mujoco>
