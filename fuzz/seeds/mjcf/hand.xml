<mujoco>
  <site name="palm" pos="0 0 0.35" zaxis="1 0 1"/>
</mujoco>
