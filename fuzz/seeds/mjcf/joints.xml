<mujoco model="joints">
  <!-- free, ball, hinge and slide joints; several joints in one body; ref; off-centre pos -->
  <default><geom type="sphere" size="0.05"/></default>
  <worldbody>
    <body name="pelvis" pos="0.1 0.2 0.9" quat="0.7071067811865476 0.7071067811865476 0 0">
      <geom/>
      <joint name="root" type="free"/>
      <site name="p0" pos="0 0.1 0"/>
      <body name="femur" pos="0 -0.1 0.08">
        <geom/>
        <joint name="hip_extra" axis="0 0 2" ref="30" pos="0.01 0.02 0"/>
        <joint name="hip_slide" type="slide" axis="0 1 0" ref="0.05" range="-0.1 0.2"/>
        <site name="f0" pos="0 -0.2 0"/>
        <body name="tibia" pos="0 -0.4 0">
          <geom/>
          <joint name="knee_flex" axis="0 0 1" range="-150 0"/>
          <joint name="knee_rot" axis="0 1 0"/>
          <joint name="knee_var" axis="1 0 0" pos="0 0.02 0"/>
          <site name="t0" pos="0 -0.2 0.03"/>
        </body>
        <joint name="hip" type="ball" range="0 90"/>
        <site name="f1" pos="0.05 0 0"/>
      </body>
      <body name="static" pos="0.2 0 0"><geom/><site name="st0"/></body>
    </body>
    <body name="box" pos="2 0 0.5" euler="0 0 45">
      <freejoint name="box_free"/>
      <geom type="box" size="0.1 0.1 0.1"/>
    </body>
  </worldbody>
</mujoco>
