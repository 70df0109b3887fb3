<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>magp_ros</name>
  <version>0.1.0</version>
  <description>
    Metric 3D geometry from a robot's cameras: a small multi-view transformer (MAGP) that
    turns synchronised images (plus any known intrinsics, poses and sparse depth) into metric
    depth, camera poses, point clouds and geometry tokens for policy nodes.
  </description>
  <maintainer email="magp-ros@example.com">magp_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-psutil</exec_depend>
  <exec_depend>python3-threadpoolctl</exec_depend>
  <!-- torch (CPU build, pinned), safetensors, rosbags and mcap are installed with pip from
       requirements.txt; see README.md "Using it on a real Jazzy install". -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
