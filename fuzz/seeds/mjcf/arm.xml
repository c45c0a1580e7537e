<mujocoinclude>
  <body name="arm" pos="0 0 0.3" euler="0 0 1.5707963267948966">
    <geom type="sphere" size="0.05"/>
    <joint name="arm_hinge" ref="0.2"/>
    <site name="hand" pos="0 0 0.3"/>
    <!-- not beside include_main.xml: found relative to this file (MuJoCo's fallback) -->
    <include file="hand.xml"/>
  </body>
</mujocoinclude>
