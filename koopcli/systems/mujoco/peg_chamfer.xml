<!-- The peg and chamfer of the paper (sec. V, Fig. 4) as a planar MuJoCo scene.
     A 20 mm x 60 mm peg of 0.1 kg moves in the x-z plane (slide x, slide z, hinge about y)
     above a hole 21 mm wide (1 mm clearance) whose edges are 50-degree chamfers 5 mm wide;
     the hole is 40 mm deep. Friction 0.4 (the study's peg). The actuator fx pushes the peg
     horizontally at its centre of mass (the peg_u entry's force), N.
     qpos = (x, z, theta): the peg centre, m, and its tilt, rad (0: upright). -->
<mujoco model="peg_chamfer">
  <compiler angle="degree"/>
  <option timestep="0.0005" gravity="0 0 -9.81" integrator="implicitfast"/>
  <default>
    <geom friction="0.4 0.005 0.0001" solref="0.004 1" solimp="0.95 0.99 0.0005"
          condim="3" margin="0"/>
  </default>
  <worldbody>
    <!-- left side of the hole: wall below the chamfer, top surface, chamfer -->
    <geom name="left_wall" type="box" pos="-0.03025 0 -0.02298" size="0.01975 0.02 0.01702"/>
    <geom name="left_top" type="box" pos="-0.03275 0 -0.00298" size="0.01725 0.02 0.00298"/>
    <geom name="left_chamfer" type="box" pos="-0.015298 0 -0.004908"
          size="0.003889 0.02 0.003" euler="0 50 0"/>
    <!-- right side, mirrored -->
    <geom name="right_wall" type="box" pos="0.03025 0 -0.02298" size="0.01975 0.02 0.01702"/>
    <geom name="right_top" type="box" pos="0.03275 0 -0.00298" size="0.01725 0.02 0.00298"/>
    <geom name="right_chamfer" type="box" pos="0.015298 0 -0.004908"
          size="0.003889 0.02 0.003" euler="0 -50 0"/>
    <geom name="hole_floor" type="box" pos="0 0 -0.045" size="0.05 0.02 0.005"/>
    <body name="peg" pos="0 0 0">
      <joint name="x" type="slide" axis="1 0 0" damping="0"/>
      <joint name="z" type="slide" axis="0 0 1" damping="0"/>
      <joint name="theta" type="hinge" axis="0 1 0" damping="0"/>
      <geom name="peg" type="box" size="0.01 0.01 0.03" mass="0.1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x" gear="1" ctrllimited="false"/>
  </actuator>
</mujoco>
