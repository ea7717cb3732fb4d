<!-- A block tilted up about its bottom-right edge on the table (planar, x-z plane):
the second half of "levering up a block" (Hou & Mason 2019, Fig. 1c, Fig. 5).

Unit block (mass 1). The body frame sits on the pivot: the centre of a small
sphere (radius 0.01) that rounds the bottom-right edge, so turning the hinge
rolls nothing and the pivot stays on the table. At qpos0 the block is already
tilted by 20 degrees (left side up): the left edge sphere is 0.34 m above the
table, an inactive contact slot. The finger (two slides, actuated,
gravity-compensated) presses the top face 0.8 m from the pivot side, 0.001 deep
(MJX's sphere-box test reports penetrating contacts only).

Dofs (qvel order): block_x, block_z (world x and z: the slide axes are given in
the tilted body frame), block_rot (about +y; positive lifts the left
side further), finger_x, finger_z. Contacts: left_edge-table, pivot-table,
fingertip-block_box.
-->
<mujoco model="tilt_block">
  <option gravity="0 0 -9.81" timestep="0.002" cone="elliptic"/>
  <default>
    <geom margin="0.001"/>
  </default>
  <worldbody>
    <geom name="table" type="plane" size="5 5 0.1" friction="0.5" contype="1" conaffinity="0"/>
    <body name="block" pos="0.5 0 0.01" euler="0 20 0">
      <joint name="block_x" type="slide" axis="0.9396926207859084 0 0.3420201433256687"/>
      <joint name="block_z" type="slide" axis="-0.3420201433256687 0 0.9396926207859084"/>
      <joint name="block_rot" type="hinge" axis="0 1 0"/>
      <inertial pos="-0.5 0 0.49" mass="1" diaginertia="0.1667 0.1667 0.1667"/>
      <geom name="block_box" type="box" pos="-0.5 0 0.49" size="0.5 0.5 0.5" friction="0.8" contype="0" conaffinity="2"/>
      <geom name="left_edge" type="sphere" size="0.01" pos="-1 0 0" friction="0.5" contype="0" conaffinity="1"/>
      <geom name="pivot" type="sphere" size="0.01" pos="0 0 0" friction="0.5" contype="0" conaffinity="1"/>
    </body>
    <body name="finger" pos="0.093343 0 1.231766" gravcomp="1">
      <joint name="finger_x" type="slide" axis="1 0 0"/>
      <joint name="finger_z" type="slide" axis="0 0 1"/>
      <geom name="fingertip" type="sphere" size="0.02" mass="0.1" friction="0.8" contype="2" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
