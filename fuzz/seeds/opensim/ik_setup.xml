<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
	<InverseKinematicsTool name="subject01">
		<model_file>model.osim</model_file>
		<IKTaskSet>
			<objects>
				<IKMarkerTask name="RASI"><apply>true</apply><weight>10</weight></IKMarkerTask>
				<IKMarkerTask name="LASI"><apply>false</apply><weight>1</weight></IKMarkerTask>
				<IKMarkerTask name="C7"><apply>true</apply></IKMarkerTask>
				<IKCoordinateTask name="lumbar_extension"><apply>true</apply><weight>0.1</weight><value_type>manual_value</value_type><value>0</value></IKCoordinateTask>
				<IKCoordinateTask name="knee_angle_r"><apply>true</apply><weight>1</weight><value_type>default_value</value_type></IKCoordinateTask>
				<IKCoordinateTask name="hip_rotation_r"><apply>false</apply><value_type>from_file</value_type></IKCoordinateTask>
			</objects>
		</IKTaskSet>
		<marker_file>walk.trc</marker_file>
		<time_range> 0 1</time_range>
	</InverseKinematicsTool>
</OpenSimDocument>
