<?xml version="1.0"?>
<!-- The simulated calibration cell under namespace /orthocal, one process per node.
       ros2 launch orthocal_ros orthocal.launch.xml [params_file:=FILE] [vision:=true]
                                                    [mechanism:=delta] [markers:=false]
                                                    [namespace:=cell2 params_file:=FILE]
     then: ros2 service call /orthocal/plan_poses std_srvs/srv/Trigger
           ros2 service call /orthocal/calibrate std_srvs/srv/Trigger -->
<launch>
  <arg name="params_file" default="$(find-pkg-share orthocal_ros)/config/orthocal.yaml"
       description="node parameters (ros__parameters per /orthocal/NODE)"/>
  <arg name="mechanism" default="orthoglide"
       description="the mechanism of every node: orthoglide, delta, linear_delta or a mechanism file (YAML)"/>
  <arg name="markers" default="true"
       description="true: the visualizer publishes the live markers (markers/*) for RViz or Foxglove (config/orthocal.rviz, config/orthocal.foxglove.json)"/>
  <arg name="namespace" default="orthocal"
       description="the cell's namespace; a second cell on the network: namespace:=cell2 params_file:=FILE with FILE from `orthocal bringup --namespace cell2 --write-params FILE` (its sections under /cell2, frames cell2/base, cell2/camera; config/orthocal.rviz and orthocal.foxglove.json show the default namespace)"/>
  <arg name="vision" default="false"
       description="true: camera_sim renders images like a camera driver (mode vision) and board_detector measures the board in them; false: camera_sim publishes noise-model board poses"/>

  <node pkg="orthocal_ros" exec="encoder_sim" name="encoder_sim" namespace="$(var namespace)" output="screen">
    <param from="$(var params_file)"/>
    <param name="mechanism" value="$(var mechanism)"/>
  </node>
  <node pkg="orthocal_ros" exec="camera_sim" name="camera_sim" namespace="$(var namespace)" output="screen"
        unless="$(var vision)">
    <param from="$(var params_file)"/>
    <param name="mechanism" value="$(var mechanism)"/>
  </node>
  <node pkg="orthocal_ros" exec="camera_sim" name="camera_sim" namespace="$(var namespace)" output="screen"
        if="$(var vision)">
    <param from="$(var params_file)"/>
    <param name="mechanism" value="$(var mechanism)"/>
    <param name="mode" value="vision"/>
  </node>
  <node pkg="orthocal_ros" exec="board_detector" name="board_detector" namespace="$(var namespace)"
        output="screen" if="$(var vision)">
    <param from="$(var params_file)"/>
  </node>
  <node pkg="orthocal_ros" exec="planner" name="planner" namespace="$(var namespace)" output="screen">
    <param from="$(var params_file)"/>
    <param name="mechanism" value="$(var mechanism)"/>
  </node>
  <node pkg="orthocal_ros" exec="calibrator" name="calibrator" namespace="$(var namespace)" output="screen"
        unless="$(var vision)">
    <param from="$(var params_file)"/>
    <param name="mechanism" value="$(var mechanism)"/>
  </node>
  <!-- vision: the run bag records board_detector's decimated image_recorded, not image_raw -->
  <node pkg="orthocal_ros" exec="calibrator" name="calibrator" namespace="$(var namespace)" output="screen"
        if="$(var vision)">
    <param from="$(var params_file)"/>
    <param name="mechanism" value="$(var mechanism)"/>
    <remap from="image_raw" to="image_recorded"/>
  </node>
  <node pkg="orthocal_ros" exec="visualizer" name="visualizer" namespace="$(var namespace)" output="screen"
        if="$(var markers)">
    <param from="$(var params_file)"/>
    <param name="mechanism" value="$(var mechanism)"/>
  </node>
</launch>
