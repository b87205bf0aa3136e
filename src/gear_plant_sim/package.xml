<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>gear_plant_sim</name>
  <version>0.1.0</version>
  <description>Simulated plants for Gearbox AVC: the NASA-GRC gearbox model and the paper's FIR benchmark (Eq. 18).</description>
  <maintainer email="avc@example.org">Gearbox AVC developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>avc_interfaces</exec_depend>
  <exec_depend>avc_common</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
