<mujoco model="orient_radian_zyx">
  <!-- radian angles and an extrinsic (fixed-axis) euler sequence -->
  <compiler angle="radian" eulerseq="ZYX"/>
  <default><geom type="sphere" size="0.05"/></default>
  <worldbody>
    <body name="e1" euler="0.3 -0.7 1.2"><geom/><joint name="h" ref="0.4" range="-1 1"/></body>
    <body name="aa" axisangle="0 1 0 1.5707963267948966"><geom/><joint name="b" type="ball" range="0 1.2"/></body>
    <site name="s" euler="1.5707963267948966 0 0"/>
  </worldbody>
</mujoco>
