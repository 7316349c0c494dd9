<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>orstereo_ros</name>
  <version>0.1.0</version>
  <description>
    High-resolution learned stereo depth (ORStereo, occlusion-aware recurrent stereo) for
    ROS 2: DisparityImage, depth and PointCloud2 from a rectified stereo pair, with an OpenCV
    SGBM fallback, MCAP bag replay and offline tools.
  </description>
  <maintainer email="orstereo@example.com">orstereo_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every third-party import of orstereo_ros/ and launch/ is declared here with its rosdep
       key (ROS packages by name; Python packages with the keys of rosdistro's
       rosdep/python.yaml, pip keys among them: mcap-ros2-support, python3-onnxruntime-pip,
       python3-simplejpeg-pip); test/test_package_dependencies.py checks it.
       Seven imports have no rosdep key in rosdistro and are pip requirements instead
       (README, "In a ROS 2 workspace"):
         safetensors        (import safetensors: model checkpoints)
         mcap               (import mcap: bag reader and writer)
         ray                (import ray: process_bag on Ray, a fleet of bags as tasks)
         fsspec, s3fs       (import fsspec, s3fs: process_bag on s3:// inputs and outputs)
         onnx, onnxscript   (import onnx, onnxscript: python -m orstereo_ros.export only)
       pip install safetensors mcap ray fsspec s3fs onnx onnxscript -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>stereo_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-skimage</exec_depend>
  <!-- mcap_ros2: CDR decoding of bag messages (pip, through rosdep) -->
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- simplejpeg: jpeg CompressedImage input, libjpeg-turbo that reports corrupt data -->
  <exec_depend>python3-simplejpeg-pip</exec_depend>
  <!-- onnxruntime: runtime onnxruntime, on the CPU. For CUDA / TensorRT give rosdep this
       key to skip (README) and install onnxruntime-gpu (key python3-onnxruntime-gpu-pip) or
       the JetPack wheel on a Jetson instead: both are the module onnxruntime, and must not
       be installed together. -->
  <exec_depend>python3-onnxruntime-pip</exec_depend>
  <!-- The learned backends; without torch the node runs sgbm (docs/NODE.md). The distribution
       package can be older than the torch the code is tested with (2.13) and CPU only: for
       CUDA, install the PyTorch wheel with pip instead. -->
  <exec_depend>python3-torch</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
