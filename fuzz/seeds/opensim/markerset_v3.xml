<?xml version="1.0" encoding="UTF-8"?>
<OpenSimDocument Version="30000">
  <MarkerSet>
    <objects>
      <Marker name="RHEE"><body>calcn_r</body><location>-0.01 0.03 0</location><fixed>false</fixed></Marker>
      <Marker name="LHEE"><body>calcn_l</body><location>-0.01 0.03 -0</location></Marker>
      <Marker name="RTOE"><body>toes_r</body><location>0.04 0.005 -0.01</location></Marker>
      <Marker name="RWRA"><body>radius_r</body><location>0 -0.25 0.035</location></Marker>
      <Marker name="RHND"><body>hand_r</body><location>-0.015 -0.085 0.03</location></Marker>
    </objects>
  </MarkerSet>
</OpenSimDocument>
