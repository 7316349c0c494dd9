"""MCAP bags in the rosbag2 layout: reader, writer, QoS and metadata (no rosbag2 needed)."""

from orstereo_ros.bag.metadata import BagMetadata, FileInfo, TopicMetadata
from orstereo_ros.bag.qos import RELIABLE, SENSOR_DATA, QosProfile
from orstereo_ros.bag.reader import BagMessage, BagReader, TopicInfo, bag_files
from orstereo_ros.bag.writer import BagWriter, Compression
from orstereo_ros.stamps import stamp_ns

__all__ = [
    'RELIABLE', 'SENSOR_DATA', 'BagMessage', 'BagMetadata', 'BagReader', 'BagWriter',
    'Compression', 'FileInfo', 'QosProfile', 'TopicInfo', 'TopicMetadata', 'bag_files',
    'stamp_ns',
]
