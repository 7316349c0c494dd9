"""Small messages of the stereo types for the bag and app tests, and the real rosbag2 samples."""

from __future__ import annotations

from pathlib import Path

import numpy as np

SAMPLES = Path(__file__).resolve().parents[2] / '..' / 'shared' / 'data' / 'rosbag2_mcap_samples'
SAMPLES = SAMPLES.resolve()


def make_header(stamp_ns: int, frame_id: str = 'left_optical'):
    from std_msgs.msg import Header

    header = Header(frame_id=frame_id)
    header.stamp.sec, header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    return header


def make_image(stamp_ns: int, height: int = 6, width: int = 8, seed: int = 0):
    from sensor_msgs.msg import Image

    data = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    return Image(header=make_header(stamp_ns), height=height, width=width, encoding='rgb8',
                 is_bigendian=0, step=width * 3, data=data.tobytes())


def make_camera_info(stamp_ns: int, height: int = 6, width: int = 8, tx: float = 0.0):
    from sensor_msgs.msg import CameraInfo

    info = CameraInfo(header=make_header(stamp_ns), height=height, width=width,
                      distortion_model='plumb_bob')
    info.d = [0.0] * 5
    info.k = [100.0, 0.0, 4.0, 0.0, 100.0, 3.0, 0.0, 0.0, 1.0]
    info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    info.p = [100.0, 0.0, 4.0, tx, 0.0, 100.0, 3.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    return info


def make_disparity(stamp_ns: int, height: int = 6, width: int = 8):
    from stereo_msgs.msg import DisparityImage

    disp = np.linspace(1.0, 20.0, height * width, dtype=np.float32).reshape(height, width)
    msg = DisparityImage(header=make_header(stamp_ns), f=100.0, t=0.1, min_disparity=0.0,
                         max_disparity=64.0, delta_d=0.0625)
    msg.image.header = make_header(stamp_ns)
    msg.image.height, msg.image.width, msg.image.encoding = height, width, '32FC1'
    msg.image.step = width * 4
    msg.image.data = disp.tobytes()
    msg.valid_window.width, msg.valid_window.height = width, height
    return msg


def make_cloud(stamp_ns: int, height: int = 6, width: int = 8):
    from sensor_msgs.msg import PointCloud2, PointField

    pts = np.random.default_rng(1).random((height, width, 4), dtype=np.float32)
    fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
              for i, n in enumerate('xyz')]
    fields.append(PointField(name='rgb', offset=12, datatype=PointField.FLOAT32, count=1))
    return PointCloud2(header=make_header(stamp_ns), height=height, width=width, fields=fields,
                       is_bigendian=False, point_step=16, row_step=16 * width,
                       data=pts.tobytes(), is_dense=False)


