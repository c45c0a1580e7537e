<?xml version="1.0" encoding="UTF-8"?>
<OpenSimDocument Version="40000">
	<IKTaskSet name="gait2392_lab_tasks">
		<objects>
			<IKMarkerTask name="R.ASIS">
				<apply>true</apply>
				<weight>10</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Thigh.Upper">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Thigh.Front">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Thigh.Rear">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Knee.Lat">
				<apply>true</apply>
				<weight>10</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Knee.Med">
				<apply>true</apply>
				<weight>10</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Shank.Upper">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Shank.Front">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Shank.Rear">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Ankle.Lat">
				<apply>true</apply>
				<weight>10</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Ankle.Med">
				<apply>true</apply>
				<weight>10</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Heel">
				<apply>true</apply>
				<weight>10</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Midfoot.Sup">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Midfoot.Lat">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Toe.Tip">
				<apply>true</apply>
				<weight>5</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.ASIS">
				<apply>true</apply>
				<weight>10</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Thigh.Upper">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Thigh.Front">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Thigh.Rear">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Knee.Lat">
				<apply>true</apply>
				<weight>10</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Knee.Med">
				<apply>true</apply>
				<weight>10</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Shank.Upper">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Shank.Front">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Shank.Rear">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Ankle.Lat">
				<apply>true</apply>
				<weight>10</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Ankle.Med">
				<apply>true</apply>
				<weight>10</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Heel">
				<apply>true</apply>
				<weight>10</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Midfoot.Sup">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Midfoot.Lat">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Toe.Tip">
				<apply>true</apply>
				<weight>5</weight>
			</IKMarkerTask>
			<IKMarkerTask name="V.Sacral">
				<apply>true</apply>
				<weight>10</weight>
			</IKMarkerTask>
			<IKMarkerTask name="Sternum">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
			<IKMarkerTask name="R.Acromium">
				<apply>true</apply>
				<weight>5</weight>
			</IKMarkerTask>
			<IKMarkerTask name="L.Acromium">
				<apply>true</apply>
				<weight>5</weight>
			</IKMarkerTask>
			<IKMarkerTask name="Top.Head">
				<apply>true</apply>
				<weight>1</weight>
			</IKMarkerTask>
		</objects>
	</IKTaskSet>
</OpenSimDocument>
