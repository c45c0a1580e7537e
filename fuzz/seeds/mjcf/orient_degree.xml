<mujoco model="orient_degree">
  <!-- every orientation syntax, default angle unit (degree), default eulerseq (xyz) -->
  <default><geom type="sphere" size="0.05"/></default>
  <worldbody>
    <body name="euler" euler="90 0 0"><geom/><joint/></body>
    <body name="euler3" euler="30 -45 60"><geom/><joint/></body>
    <body name="axisangle" axisangle="1 1 0 120"><geom/><joint/></body>
    <body name="quat" quat="2 0 2 0"><geom/><joint/></body>
    <body name="xyaxes" xyaxes="0 1 0 -1 0 0"><geom/><joint/></body>
    <body name="xyaxes_skew" xyaxes="1 1 0 0 1 1"><geom/><joint/></body>
    <body name="xyaxes_flip" xyaxes="-1 0 0 0 1 0"><geom/><joint/></body>
    <body name="xyaxes_b2" xyaxes="-1 0 0 0 -1 0.1"><geom/><joint/></body>
    <body name="zaxis" zaxis="0 1 0"><geom/><joint/></body>
    <body name="zaxis_down" zaxis="0 0 -1"><geom/><joint/></body>
    <body name="zaxis_skew" zaxis="1 2 3"><geom/><joint/></body>
    <site name="s_euler" euler="0 -30 15"/>
    <site name="s_axisangle" axisangle="0 0 -2 90"/>
    <site name="s_xyaxes" xyaxes="0 0 1 0 1 0"/>
  </worldbody>
</mujoco>
