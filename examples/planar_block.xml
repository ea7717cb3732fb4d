<!-- The paper's planar block (Hou & Mason 2019, Sec. V, Fig. 7) in MuJoCo's x-z plane.

Unit block (mass 1, centre at x = 0, z = 0.5) on the ground, pushed by a point
finger on its top face. Dofs (qvel order): block_x, block_z (slides of the
centre), block_rot (hinge about +y through the centre), finger_x, finger_z.
jaxscore.mjx detects the x-z plane: d = 2, tangents n x (-y) (+x on the ground).
The builder jaxscore.builders.planar_block uses (x, y) = MuJoCo (x, z) and an
angle counter-clockwise in that plane, i.e. omega_builder = -qvel[block_rot].

Contacts (MJX slot order): left_corner-floor, right_corner-floor (normal +z),
fingertip-block_box (normal -z, from the finger into the block).

Modelling choices, each because of how MJX collides:
* The ground line contact is two small spheres whose lowest points are the bottom
  corners (a box on a plane gives four corners, two per x-z point). They rest at
  zero distance; the geom margin makes such contacts active (dist < margin).
* MJX's sphere-box test reports penetrating contacts only, and the contact point
  is the midpoint of the penetration. So the box's collision top sits 0.0005 above
  the block's nominal top (z = 1) and the finger rests 0.001 deep in it: the
  contact point is exactly on the nominal top face. The finger's qpos is its
  offset from (0, 1.0195): qpos = (0, 0, 0, p_x, 0) presses at x = p_x.
* The finger is gravity-compensated, so it adds no external force (the builder's
  point finger is massless). Collision bits: the floor touches only the corner
  spheres (bit 1), the finger only the box (bit 2).
-->
<mujoco model="planar_block">
  <option gravity="0 0 -9.81" timestep="0.002" cone="elliptic"/>
  <default>
    <geom margin="0.001"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1" friction="0.3" contype="1" conaffinity="0"/>
    <body name="block" pos="0 0 0.5">
      <joint name="block_x" type="slide" axis="1 0 0"/>
      <joint name="block_z" type="slide" axis="0 0 1"/>
      <joint name="block_rot" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.1667 0.1667 0.1667"/>
      <geom name="block_box" type="box" pos="0 0 0.00025" size="0.5 0.5 0.50025" friction="0.8" contype="0" conaffinity="2"/>
      <geom name="left_corner" type="sphere" size="0.01" pos="-0.5 0 -0.49" friction="0.3" contype="0" conaffinity="1"/>
      <geom name="right_corner" type="sphere" size="0.01" pos="0.5 0 -0.49" friction="0.3" contype="0" conaffinity="1"/>
    </body>
    <body name="finger" pos="0 0 1.0195" gravcomp="1">
      <joint name="finger_x" type="slide" axis="1 0 0"/>
      <joint name="finger_z" type="slide" axis="0 0 1"/>
      <geom name="fingertip" type="sphere" size="0.02" mass="0.1" friction="0.8" contype="2" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
