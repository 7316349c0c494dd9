# Default parameters of the orstereo_ros stereo_node (first version; the node's declarations
# are authoritative and may add more). `/**` matches the node in any namespace.
/**:
  ros__parameters:
    # matcher: 'orstereo' (learned, two-phase), 'orstereo_phase1' or 'sgbm' (classical fallback)
    backend: orstereo
    weights: ''              # '' = the weights shipped in share/orstereo_ros/weights
    device: auto             # auto | cpu | cuda
    max_disparity: 256       # px at full resolution (sgbm rounds up to a multiple of 16)
    # synchronizer (stereo_image_proc names)
    queue_size: 5
    approximate_sync: false
    approximate_sync_tolerance_seconds: 0.0
    # outputs
    publish_point_cloud: true
    avoid_point_cloud_padding: false   # true: 16/12 B per point instead of 32/16
    use_color: true
    point_cloud_stride: 1              # decimation in both directions
    point_cloud_organized: true        # false: valid points only (height 1)
    min_depth: 0.0                     # m
    max_depth: 0.0                     # m; 0 = no limit
    occlusion_threshold: 0.5           # drop cloud points whose occlusion probability exceeds it
