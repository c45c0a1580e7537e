<mujoco model="classes">
  <!-- nested default classes, childclass inheritance and class override -->
  <default>
    <geom type="sphere" size="0.05"/>
    <joint axis="0 1 0" range="-10 10"/>
    <site pos="0 0 0.1"/>
    <default class="leg">
      <joint axis="1 0 0" ref="5"/>
      <site euler="0 0 90"/>
      <default class="knee">
        <joint range="-120 5" limited="true"/>
        <site pos="0.2 0 0" quat="0 0 0 2"/>
      </default>
    </default>
    <default class="slider">
      <joint type="slide" axis="0 0 3" range="-0.5 0.5" ref="0.25"/>
    </default>
    <default class="free">
      <joint limited="false"/>
    </default>
  </default>
  <worldbody>
    <body name="root" pos="0 0 1">
      <geom/>
      <joint name="j_main"/>
      <site name="s_main"/>
      <body name="thigh" childclass="leg" pos="0 0 -0.4">
        <geom/>
        <joint name="j_leg"/>
        <joint name="j_leg_knee" class="knee"/>
        <site name="s_leg"/>
        <site name="s_knee" class="knee"/>
        <site name="s_leg_own_orient" axisangle="0 1 0 30"/>
        <body name="shank" pos="0 0 -0.4">
          <geom/>
          <joint name="j_inherited"/>
          <joint name="j_slide" class="slider"/>
          <joint name="j_unlimited" class="free" range="-1 1"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
