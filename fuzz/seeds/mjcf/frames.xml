<mujoco model="frames">
  <!-- frames fold into children; sites are ordered by body even when declared after child bodies -->
  <default>
    <geom type="sphere" size="0.05"/>
    <default class="red"><site pos="0 0.3 0"/></default>
  </default>
  <worldbody>
    <site name="w0" pos="0 0 2"/>
    <frame pos="1 0 0" euler="0 0 90">
      <body name="a" pos="1 0 0">
        <geom/>
        <joint name="ja" type="hinge" axis="0 1 0" pos="0.1 0 0"/>
        <site name="a0" pos="0.5 0 0"/>
        <frame name="f_in_a" pos="0 0 0.5" zaxis="1 0 0" childclass="red">
          <site name="a1"/>
          <joint name="ja_in_frame" axis="0 1 0" pos="0.1 0 0"/>
          <frame pos="0.1 0.2 0.3" quat="1 1 0 0">
            <body name="b" pos="0 0 0.2" euler="10 20 30">
              <geom/>
              <joint name="jb" type="slide" axis="1 1 0"/>
              <site name="b0" pos="0.1 0 0"/>
            </body>
          </frame>
          <site name="a2" pos="0 0 1" euler="0 90 0"/>
        </frame>
        <site name="a3"/>
      </body>
    </frame>
    <body name="c" pos="0 0 1">
      <geom/>
      <freejoint name="root_c"/>
      <site name="c0" pos="0 0.1 0"/>
    </body>
    <frame pos="0 0 3" euler="45 0 0">
      <body name="target" mocap="true" pos="0 1 0"><geom/></body>
    </frame>
    <frame euler="0 0 -90">
      <site name="w1" pos="1 0 0"/>
    </frame>
  </worldbody>
</mujoco>
