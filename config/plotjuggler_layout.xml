<?xml version='1.0' encoding='UTF-8'?>
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="crank_sim" containers="1">
   <Container>
    <DockSplitter orientation="|" sizes="0.6;0.4" count="2">
     <DockSplitter orientation="-" count="4" sizes="0.2500;0.2500;0.2500;0.2500">
      <DockArea name="twist">
       <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0" />
        <limitY />
        <curve name="twist" color="#1f77b4" />
       </plot>
      </DockArea>
      <DockArea name="tangential bending">
       <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0" />
        <limitY />
        <curve name="/crank/joint_states/u_t1/position" color="#1f77b4" />
        <curve name="/crank/joint_states/u_t2/position" color="#d62728" />
       </plot>
      </DockArea>
      <DockArea name="radial bending">
       <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0" />
        <limitY />
        <curve name="/crank/joint_states/u_n1/position" color="#1f77b4" />
        <curve name="/crank/joint_states/u_n2/position" color="#d62728" />
       </plot>
      </DockArea>
      <DockArea name="angles">
       <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0" />
        <limitY />
        <curve name="/crank/joint_states/phi_L/position" color="#1f77b4" />
        <curve name="/crank/joint_states/phi_P/position" color="#d62728" />
        <curve name="/crank/joint_states/phi_TVD/position" color="#1ac938" />
        <curve name="/crank/joint_states/phi_D/position" color="#ff7f0e" />
       </plot>
      </DockArea>
     </DockSplitter>
     <DockSplitter orientation="-" count="3" sizes="0.3333;0.3333;0.3333">
      <DockArea name="speed">
       <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0" />
        <limitY />
        <curve name="/crank/speed_rpm/data" color="#1f77b4" />
       </plot>
      </DockArea>
      <DockArea name="load">
       <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0" />
        <limitY />
        <curve name="/crank/load/data" color="#1f77b4" />
       </plot>
      </DockArea>
      <DockArea name="diagnostics">
       <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0" />
        <limitY />
        <curve name="/diagnostics/crank_sim//crank/crank_sim: simulator/real_time_factor" color="#1f77b4" />
        <curve name="/diagnostics/crank_sim//crank/crank_sim: simulator/cpu_share_of_block" color="#d62728" />
        <curve name="/diagnostics/crank_sim//crank/crank_sim: simulator/deadline_misses" color="#1ac938" />
        <curve name="/diagnostics/crank_sim//crank/crank_sim: simulator/gaps" color="#ff7f0e" />
       </plot>
      </DockArea>
     </DockSplitter>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0" />
 </tabbed_widget>
 <use_relative_time_offset enabled="1" />
 <Plugins>
  <plugin ID="ROS2 Topic Subscriber">
   <use_header_stamp value="true" />
   <discard_large_arrays value="true" />
   <max_array_size value="100" />
   <selected_topics>
    <topic name="/crank/joint_states" />
    <topic name="/crank/speed_rpm" />
    <topic name="/crank/load" />
    <topic name="/diagnostics" />
   </selected_topics>
  </plugin>
 </Plugins>
 <customMathEquations>
  <snippet name="twist">
   <global />
   <function>return value - v1</function>
   <linked_source>/crank/joint_states/phi_L/position</linked_source>
   <additional_sources>
    <v1>/crank/joint_states/phi_P/position</v1>
   </additional_sources>
  </snippet>
 </customMathEquations>
</root>
