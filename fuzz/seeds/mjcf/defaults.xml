<mujoco>
  <compiler angle="radian"/>
  <default>
    <joint axis="1 0 0" range="-1 1"/>
  </default>
</mujoco>
