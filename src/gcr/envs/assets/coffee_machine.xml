<!-- gcr's coffee machine (written for gcr; no MimicGen asset). Frame: origin on the table top under the
     centre of the pod holder, +x away from the robot, +y towards the machine's body. The holder is a cylindrical
     cup of inner radius 0.025 m and depth 0.048 m made of 16 wall boxes on a base plate; the lid is hinged on the
     robot's side of the cup (axis -y, 0 = closed) and rests open past vertical against its upper limit. The lid is
     a child of the machine body, so it never collides with the cup: the joint's lower limit is what closes it. -->
<mujoco model="gcr_coffee_machine">
  <asset>
    <material name="gcr_coffee_body" rgba="0.18 0.18 0.2 1" specular="0.3" shininess="0.3"/>
    <material name="gcr_coffee_steel" rgba="0.72 0.74 0.78 1" specular="0.6" shininess="0.6"/>
    <material name="gcr_coffee_lid" rgba="0.1 0.35 0.75 1" specular="0.4" shininess="0.4"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <geom name="plate" type="box" size="0.065 0.115 0.01" pos="0 0.07 0.01" group="0" material="gcr_coffee_body"/>
        <geom name="wall0" type="box" size="0.0030 0.0067 0.0240" pos="0.02800 0.00000 0.0440" euler="0 0 0.00000" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall1" type="box" size="0.0030 0.0067 0.0240" pos="0.02587 0.01072 0.0440" euler="0 0 0.39270" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall2" type="box" size="0.0030 0.0067 0.0240" pos="0.01980 0.01980 0.0440" euler="0 0 0.78540" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall3" type="box" size="0.0030 0.0067 0.0240" pos="0.01072 0.02587 0.0440" euler="0 0 1.17810" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall4" type="box" size="0.0030 0.0067 0.0240" pos="0.00000 0.02800 0.0440" euler="0 0 1.57080" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall5" type="box" size="0.0030 0.0067 0.0240" pos="-0.01072 0.02587 0.0440" euler="0 0 1.96350" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall6" type="box" size="0.0030 0.0067 0.0240" pos="-0.01980 0.01980 0.0440" euler="0 0 2.35619" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall7" type="box" size="0.0030 0.0067 0.0240" pos="-0.02587 0.01072 0.0440" euler="0 0 2.74889" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall8" type="box" size="0.0030 0.0067 0.0240" pos="-0.02800 0.00000 0.0440" euler="0 0 3.14159" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall9" type="box" size="0.0030 0.0067 0.0240" pos="-0.02587 -0.01072 0.0440" euler="0 0 3.53429" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall10" type="box" size="0.0030 0.0067 0.0240" pos="-0.01980 -0.01980 0.0440" euler="0 0 3.92699" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall11" type="box" size="0.0030 0.0067 0.0240" pos="-0.01072 -0.02587 0.0440" euler="0 0 4.31969" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall12" type="box" size="0.0030 0.0067 0.0240" pos="-0.00000 -0.02800 0.0440" euler="0 0 4.71239" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall13" type="box" size="0.0030 0.0067 0.0240" pos="0.01072 -0.02587 0.0440" euler="0 0 5.10509" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall14" type="box" size="0.0030 0.0067 0.0240" pos="0.01980 -0.01980 0.0440" euler="0 0 5.49779" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="wall15" type="box" size="0.0030 0.0067 0.0240" pos="0.02587 -0.01072 0.0440" euler="0 0 5.89049" group="0" material="gcr_coffee_steel" friction="0.15 0.005 0.0001"/>
        <geom name="tower" type="box" size="0.05 0.035 0.1" pos="0 0.15 0.12" group="0" material="gcr_coffee_body"/>
        <geom name="post_a" type="box" size="0.004 0.004 0.0265" pos="-0.047 -0.04 0.0465" group="0" material="gcr_coffee_steel"/>
        <geom name="post_b" type="box" size="0.004 0.004 0.0265" pos="-0.047 0.04 0.0465" group="0" material="gcr_coffee_steel"/>
        <site name="holder_floor" pos="0 0 0.02" size="0.004" rgba="0 0 0 0"/>
        <site name="holder_rim" pos="0 0 0.068" size="0.004" rgba="0 0 0 0"/>
        <body name="lid" pos="-0.04 0 0.07300000000000001">
          <inertial pos="0.04 0 0" mass="0.05" diaginertia="2.1e-5 2.8e-5 4.8e-5"/>
          <joint name="hinge" type="hinge" axis="0 -1 0" range="0 1.92" limited="true" damping="0.006" armature="0.0002"/>
          <geom name="lid_plate" type="box" size="0.04 0.036 0.004" pos="0.04 0 0" group="0" material="gcr_coffee_lid" friction="1 0.005 0.0001"/>
          <site name="hinge_site" pos="0 0 0" size="0.004" rgba="0 0 0 0"/>
        </body>
      </body>
      <site rgba="0 0 0 0" size="0.005" pos="0 0 0" name="bottom_site"/>
      <site rgba="0 0 0 0" size="0.005" pos="0 0 0.21" name="top_site"/>
      <site rgba="0 0 0 0" size="0.005" pos="0.065 0.115 0" name="horizontal_radius_site"/>
    </body>
  </worldbody>
</mujoco>
