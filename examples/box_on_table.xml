<!-- A box on a table pushed by a point finger on its top face (spatial, d = 3).

The box (0.4 x 0.3 x 0.2 m, mass 1) rests flat on the table: its face-to-face
contact is modelled by the four bottom corners, so the four normal rows of N have
rank 3 (a redundant face contact: S_crash uses Row(N)). The finger is a small
gravity-compensated sphere with three slides (actuated), resting 0.001 deep in the
box's top face (MJX's sphere-box test reports penetrating contacts only; the
contact point is the midpoint of the penetration, z = 0.1994).

Dofs (qvel order): box free joint (6: world linear velocity of the box centre,
body-frame angular velocity), finger_x, finger_y, finger_z.
Contacts (MJX slot order): four table-box corner slots (normal +z), then
fingertip-box (normal -z). The box rests 0.0001 deep in the table: at exactly zero
distance MJX's plane-box test drops one of the four corners even with a margin.
-->
<mujoco model="box_on_table">
  <option gravity="0 0 -9.81" timestep="0.002" cone="elliptic"/>
  <default>
    <geom margin="0.001"/>
  </default>
  <worldbody>
    <geom name="table" type="plane" size="2 2 0.1" friction="0.4"/>
    <body name="box" pos="0 0 0.0999">
      <freejoint name="box_free"/>
      <geom name="box_geom" type="box" size="0.2 0.15 0.1" mass="1" friction="0.4"/>
    </body>
    <body name="finger" pos="0 0 0.2089" gravcomp="1">
      <joint name="finger_x" type="slide" axis="1 0 0"/>
      <joint name="finger_y" type="slide" axis="0 1 0"/>
      <joint name="finger_z" type="slide" axis="0 0 1"/>
      <geom name="fingertip" type="sphere" size="0.01" mass="0.05" friction="0.9"/>
    </body>
  </worldbody>
</mujoco>
