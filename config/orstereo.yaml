# Default parameters of the orstereo_ros stereo_node: exactly the declarations in
# orstereo_ros/ros/params.py (test/node/test_params.py checks that they agree).
# `/**` matches the node under any name and namespace. [live] = may be changed at runtime
# (`ros2 param set`), taking effect at the next frame; the others are read at start-up.
/**:
  ros__parameters:
    # matcher
    backend: orstereo        # orstereo | orstereo_phase1 | sgbm; orstereo without weights -> sgbm
    weights: ''              # '' = the weights shipped in the package (orstereo_ros/weights/)
    device: auto             # auto | cpu | cuda | cuda:N
    precision: fp32          # fp32 | fp16 | bf16 (CUDA only; CPU runs fp32)
    # engine [live]
    phase1_width: 1024       # px, multiple of 32; narrower inputs run phase 1 only
    patch_size: 512          # px, multiple of 32
    patch_overlap: 32        # px, <= patch_size / 2
    rru_iterations: [4, 4]   # [phase 1, phase 2]
    patch_batch: 4           # phase-2 patches per forward; halved on CUDA out-of-memory
    initializer: sgbm        # sgbm | network
    max_disparity: 256       # px at full resolution (sgbm rounds up to a multiple of 16)
    min_disparity: 0         # px; smaller disparities are published invalid
    disparity_range: 0       # px; > 0: search up to min_disparity + disparity_range
    # outputs [live]
    occlusion_threshold: 0.5             # occlusion mask = probability > threshold
    publish_occlusion_probability: false # also publish occlusion_probability (32FC1)
    min_confidence: 0.0                  # below it: NaN in depth, out of the cloud; 0 = keep all
    publish_disparity_color: false       # also publish disparity/image_color (bgr8)
    publish_point_cloud: true
    point_cloud_stride: 1                # decimation in both directions
    point_cloud_organized: true          # false: valid points only (height 1)
    avoid_point_cloud_padding: false     # true: 16/12 B per point instead of 32/16
    use_color: true
    min_depth: 0.0                       # m
    max_depth: 0.0                       # m; 0 = no limit
    point_cloud_drop_occluded: true      # leave occluded pixels out of the cloud
    # behaviour [live]
    always_process: false    # true: process without subscribers (bag runs); false: lazy
    # synchronizer (stereo_image_proc names) and camera_info
    queue_size: 5
    approximate_sync: false
    approximate_sync_tolerance_seconds: 0.0   # 0 = unbounded
    image_transport: raw     # raw | compressed (<side>/image_rect/compressed, jpeg / png)
    use_system_default_qos: false  # true: system default QoS, no qos_overrides
    cache_camera_info: true  # true: sync the images, use the latest camera_info (works
                             # without camera_info); false: sync all four topics by stamp
    # QoS: subscriptions are SensorDataQoS, publishers reliable depth 1; override per topic:
    # qos_overrides./stereo/left/image_rect.subscription.reliability: reliable
