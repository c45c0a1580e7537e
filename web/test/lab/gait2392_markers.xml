<?xml version="1.0" encoding="UTF-8"?>
<!-- Synthetic Gait2392-style marker set (tools/fixtures/lab_protocol.py); locations in metres. -->
<OpenSimDocument Version="40000">
	<MarkerSet name="gait2392_lab">
		<objects>
			<Marker name="R.ASIS">
				<socket_parent_frame>/bodyset/pelvis</socket_parent_frame>
				<location>-0.022000 -0.002000 0.144000</location>
				<fixed>true</fixed>
			</Marker>
			<Marker name="R.Thigh.Upper">
				<socket_parent_frame>/bodyset/femur_r</socket_parent_frame>
				<location>0.000000 -0.120000 0.075000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="R.Thigh.Front">
				<socket_parent_frame>/bodyset/femur_r</socket_parent_frame>
				<location>0.075000 -0.250000 0.000000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="R.Thigh.Rear">
				<socket_parent_frame>/bodyset/femur_r</socket_parent_frame>
				<location>-0.040000 -0.300000 0.055000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="R.Knee.Lat">
				<socket_parent_frame>/bodyset/tibia_r</socket_parent_frame>
				<location>0.000000 0.000000 0.050000</location>
				<fixed>true</fixed>
			</Marker>
			<Marker name="R.Knee.Med">
				<socket_parent_frame>/bodyset/tibia_r</socket_parent_frame>
				<location>0.000000 0.000000 -0.050000</location>
				<fixed>true</fixed>
			</Marker>
			<Marker name="R.Shank.Upper">
				<socket_parent_frame>/bodyset/tibia_r</socket_parent_frame>
				<location>0.020000 -0.100000 0.055000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="R.Shank.Front">
				<socket_parent_frame>/bodyset/tibia_r</socket_parent_frame>
				<location>0.050000 -0.220000 0.000000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="R.Shank.Rear">
				<socket_parent_frame>/bodyset/tibia_r</socket_parent_frame>
				<location>-0.040000 -0.250000 0.040000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="R.Ankle.Lat">
				<socket_parent_frame>/bodyset/talus_r</socket_parent_frame>
				<location>-0.010000 -0.010000 0.040000</location>
				<fixed>true</fixed>
			</Marker>
			<Marker name="R.Ankle.Med">
				<socket_parent_frame>/bodyset/talus_r</socket_parent_frame>
				<location>-0.010000 -0.010000 -0.040000</location>
				<fixed>true</fixed>
			</Marker>
			<Marker name="R.Heel">
				<socket_parent_frame>/bodyset/calcn_r</socket_parent_frame>
				<location>-0.015000 0.030000 0.000000</location>
				<fixed>true</fixed>
			</Marker>
			<Marker name="R.Midfoot.Sup">
				<socket_parent_frame>/bodyset/calcn_r</socket_parent_frame>
				<location>0.100000 0.050000 0.000000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="R.Midfoot.Lat">
				<socket_parent_frame>/bodyset/calcn_r</socket_parent_frame>
				<location>0.150000 0.005000 0.045000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="R.Toe.Tip">
				<socket_parent_frame>/bodyset/toes_r</socket_parent_frame>
				<location>0.055000 0.005000 -0.025000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="L.ASIS">
				<socket_parent_frame>/bodyset/pelvis</socket_parent_frame>
				<location>-0.022000 -0.002000 -0.144000</location>
				<fixed>true</fixed>
			</Marker>
			<Marker name="L.Thigh.Upper">
				<socket_parent_frame>/bodyset/femur_l</socket_parent_frame>
				<location>0.000000 -0.120000 -0.075000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="L.Thigh.Front">
				<socket_parent_frame>/bodyset/femur_l</socket_parent_frame>
				<location>0.075000 -0.250000 -0.000000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="L.Thigh.Rear">
				<socket_parent_frame>/bodyset/femur_l</socket_parent_frame>
				<location>-0.040000 -0.300000 -0.055000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="L.Knee.Lat">
				<socket_parent_frame>/bodyset/tibia_l</socket_parent_frame>
				<location>0.000000 0.000000 -0.050000</location>
				<fixed>true</fixed>
			</Marker>
			<Marker name="L.Knee.Med">
				<socket_parent_frame>/bodyset/tibia_l</socket_parent_frame>
				<location>0.000000 0.000000 0.050000</location>
				<fixed>true</fixed>
			</Marker>
			<Marker name="L.Shank.Upper">
				<socket_parent_frame>/bodyset/tibia_l</socket_parent_frame>
				<location>0.020000 -0.100000 -0.055000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="L.Shank.Front">
				<socket_parent_frame>/bodyset/tibia_l</socket_parent_frame>
				<location>0.050000 -0.220000 -0.000000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="L.Shank.Rear">
				<socket_parent_frame>/bodyset/tibia_l</socket_parent_frame>
				<location>-0.040000 -0.250000 -0.040000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="L.Ankle.Lat">
				<socket_parent_frame>/bodyset/talus_l</socket_parent_frame>
				<location>-0.010000 -0.010000 -0.040000</location>
				<fixed>true</fixed>
			</Marker>
			<Marker name="L.Ankle.Med">
				<socket_parent_frame>/bodyset/talus_l</socket_parent_frame>
				<location>-0.010000 -0.010000 0.040000</location>
				<fixed>true</fixed>
			</Marker>
			<Marker name="L.Heel">
				<socket_parent_frame>/bodyset/calcn_l</socket_parent_frame>
				<location>-0.015000 0.030000 0.000000</location>
				<fixed>true</fixed>
			</Marker>
			<Marker name="L.Midfoot.Sup">
				<socket_parent_frame>/bodyset/calcn_l</socket_parent_frame>
				<location>0.100000 0.050000 -0.000000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="L.Midfoot.Lat">
				<socket_parent_frame>/bodyset/calcn_l</socket_parent_frame>
				<location>0.150000 0.005000 -0.045000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="L.Toe.Tip">
				<socket_parent_frame>/bodyset/toes_l</socket_parent_frame>
				<location>0.055000 0.005000 0.025000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="V.Sacral">
				<socket_parent_frame>/bodyset/pelvis</socket_parent_frame>
				<location>-0.175000 0.030000 0.000000</location>
				<fixed>true</fixed>
			</Marker>
			<Marker name="Sternum">
				<socket_parent_frame>/bodyset/torso</socket_parent_frame>
				<location>0.115000 0.276000 0.000000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="R.Acromium">
				<socket_parent_frame>/bodyset/torso</socket_parent_frame>
				<location>-0.000000 0.441000 0.195000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="L.Acromium">
				<socket_parent_frame>/bodyset/torso</socket_parent_frame>
				<location>-0.000000 0.441000 -0.195000</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="Top.Head">
				<socket_parent_frame>/bodyset/torso</socket_parent_frame>
				<location>-0.000000 0.741460 0.000000</location>
				<fixed>false</fixed>
			</Marker>
		</objects>
	</MarkerSet>
</OpenSimDocument>
