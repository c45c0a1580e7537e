<mujoco model="orient_mixed_seq">
  <!-- mixed intrinsic/extrinsic letters and a repeated axis -->
  <compiler eulerseq="xYz"/>
  <default><geom type="sphere" size="0.05"/></default>
  <worldbody>
    <body name="m1" euler="20 30 40"><geom/><joint/></body>
  </worldbody>
  <compiler eulerseq="zxz"/>
</mujoco>
