<mujoco model="include_main">
  <!-- include splices the other file's children in place; paths are relative to the includer -->
  <include file="parts/defaults.xml"/>
  <worldbody>
    <body name="base" pos="0 0 0.5">
      <geom type="sphere" size="0.05"/>
      <joint name="base_hinge"/>
      <include file="parts/arm.xml"/>
    </body>
  </worldbody>
</mujoco>
