"""orstereo_ros: high-resolution learned stereo depth (ORStereo) for ROS 2 Jazzy."""

__version__ = '0.1.0'
