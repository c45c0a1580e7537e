<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
	<MarkerSet name="pig">
		<objects>
			<Marker name="RASI">
				<socket_parent_frame>/bodyset/pelvis</socket_parent_frame>
				<location>-0.02 0 0.13</location>
				<fixed>false</fixed>
			</Marker>
			<Marker name="LASI">
				<socket_parent_frame>/bodyset/pelvis</socket_parent_frame>
				<location>-0.02 0 -0.13</location>
				<fixed>true</fixed>
			</Marker>
			<Marker name="RKNE">
				<socket_parent_frame>/bodyset/femur_r</socket_parent_frame>
				<location>0 -0.40 0.055</location>
			</Marker>
			<Marker name="RPAT">
				<socket_parent_frame>/bodyset/patella_r</socket_parent_frame>
				<location>0.02 0 0</location>
			</Marker>
			<Marker name="C7">
				<socket_parent_frame>/bodyset/torso</socket_parent_frame>
				<location>-0.07 0.476 0</location>
			</Marker>
			<Marker name="XTRA">
				<socket_parent_frame>/bodyset/unknown_body</socket_parent_frame>
				<location>0 0 0</location>
			</Marker>
		</objects>
		<groups />
	</MarkerSet>
</OpenSimDocument>
