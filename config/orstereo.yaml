# Default parameters of the orstereo_ros stereo_node, generated from the settings' metadata
# (engine/config.py, ros/parameters/table.py):
# python -m orstereo_ros.ros.parameters.reference --yaml
# `/**` matches the node under any name and namespace. [live] = may be changed at runtime
# (`ros2 param set`), taking effect at the next frame; [static] = read at start-up.
/**:
  ros__parameters:
    # [static, orstereo | orstereo_phase1 | sgbm] stereo matcher: orstereo (learned, two-phase),
    #   orstereo_phase1 or sgbm (OpenCV, no weights, no PyTorch); a learned backend that cannot
    #   be built (no PyTorch, unloadable weights) falls back to sgbm (reported on /diagnostics)
    backend: orstereo
    # [static] safetensors checkpoint of the learned backends; empty = the shipped weights
    #   (orstereo_ros/weights/ in the installed package)
    weights: ''
    # [static, auto | cpu | cuda | cuda:N] torch device; auto = the first GPU this process was
    #   given (Ray's assignment in a Ray task, CUDA_VISIBLE_DEVICES) when CUDA sees one, else
    #   cpu (a Ray task with num_gpus 0 runs on the CPU)
    device: auto
    # [static, fp32 | fp16 | bf16] inference precision: fp16 runs the network in float16
    #   (disparities and their statistics in float32; on the CPU a slow verification mode), bf16
    #   autocast on CUDA (the CPU runs fp32)
    precision: fp32
    # [static, auto | torch | onnxruntime] what runs the network: torch (PyTorch, eager),
    #   onnxruntime (the ONNX models of onnx_dir, written by python -m orstereo_ros.export;
    #   TensorRT, CUDA or CPU provider, the first installed) or auto (onnxruntime when it is
    #   installed, the models were exported from these weights (sha256) for these iterations
    #   and, on a GPU, it has a GPU provider; else torch; /diagnostics says which ran and why)
    runtime: auto
    # [static] folder of the ONNX models for runtime onnxruntime; empty = the ones shipped with
    #   the weights (orstereo_ros/weights/onnx/)
    onnx_dir: ''
    # [live, 64..8192 step 32] width of the phase-1 pass (px); narrower inputs run phase 1 only
    phase1_width: 1024
    # [live, 64..4096 step 32] phase-2 patch side (px)
    patch_size: 512
    # [live, 0..2048] overlap of neighbouring phase-2 patches (px, at most patch_size/2)
    patch_overlap: 32
    # [live, 1..64] RRU iterations of phase 1
    phase1_iterations: 4
    # [live, 1..64] RRU iterations of phase 2 (per patch)
    phase2_iterations: 4
    # [live, 1..256] phase-2 patches per forward pass (bounds GPU memory; halved on CUDA
    #   out-of-memory, and this parameter follows)
    patch_batch: 4
    # [live, all | adaptive] phase-2 tiles refined: all, or adaptive (the phase2_fraction of
    #   them where phase 1 is most confident; the others keep the upsampled phase 1, blended
    #   with the same tile weights)
    phase2_tiles: adaptive
    # [live, 0..1] adaptive phase 2: the fraction of tiles refined (rounded up; 0 = none, 1 =
    #   all)
    phase2_fraction: 0.1
    # [live, photometric | none] phase-2 guard: photometric (per pixel, the phase-2 disparity is
    #   kept only where its 7x7-window SSIM + L1 reconstruction error (luminance) is below that
    #   of the upsampled phase 1 by phase2_guard_margin (growing with the change:
    #   phase2_guard_change), blended in over one more margin; phase 1 where a match is out of
    #   view) or none (phase 2 as it comes)
    phase2_guard: photometric
    # [live, 0..1] photometric phase-2 guard: how much lower the phase-2 window error must be
    #   (units of 0.85 x (1 - SSIM) / 2 + 0.15 x L1 on [0, 1] intensities; 0 = any improvement)
    phase2_guard_margin: 0.0025
    # [live, 0..4096] photometric phase-2 guard: the margin grows with the size of phase 2's
    #   change of the disparity, phase2_guard_margin x (1 + abs(change) / this), so a larger
    #   change needs more evidence (full-resolution px; 0 = a constant margin)
    phase2_guard_change: 1.0
    # [live, network | sgbm] phase-1 initial disparity: sgbm (OpenCV SGBM, refined by RRU + NLR)
    #   or network (BDE + BME)
    initializer: sgbm
    # [live, photometric | none] with initializer sgbm: photometric (per pixel, the refinement
    #   of SGBM is kept only where its 7x7-window reconstruction error is below SGBM's by
    #   sgbm_guard_margin, as phase2_guard judges phase 2; SGBM where the refinement is no
    #   better, the refinement where SGBM found no match) or none (the refinement as it comes)
    sgbm_guard: photometric
    # [live, 0..1] photometric sgbm guard: how much lower the refined window error must be (the
    #   units of phase2_guard_margin; 0 = any improvement)
    sgbm_guard_margin: 0.005
    # [live, 1..4096] disparity search range at full resolution (px); sgbm rounds it up to a
    #   multiple of 16
    max_disparity: 256
    # [live, 0..4095] smallest valid disparity (px, stereo_image_proc); smaller ones are
    #   published invalid
    min_disparity: 0
    # [live, 0..4096] stereo_image_proc: search up to min_disparity + disparity_range (px)
    #   instead of max_disparity; 0 = use max_disparity
    disparity_range: 0
    # [live, 0..1] occlusion probability above which a pixel is occluded (occlusion mask 255,
    #   and invalid in disparity, depth and cloud)
    occlusion_threshold: 0.5
    # [live] also publish occlusion_probability (32FC1)
    publish_occlusion_probability: false
    # [live, 0..1] pixels whose confidence is below this are invalid in disparity, depth and
    #   cloud; 0 = no confidence limit
    min_confidence: 0.0
    # [live, 0..255] pixels where the left image is flat, the 5x5 mean of abs(I(x+1) - I(x-1)) /
    #   2 (8-bit grey levels) below this (clipped or uniform surfaces), are invalid in
    #   disparity, depth and cloud; 0 = no texture limit
    min_texture: 0.1
    # [live] also publish disparity/image_color (bgr8, colourised over the disparity window) for
    #   viewers without DisparityImage
    publish_disparity_color: false
    # [live] publish points2 (needs camera_info)
    publish_point_cloud: true
    # [live, 1..64] point cloud decimation in both directions
    point_cloud_stride: 1
    # [live] organized cloud (image grid, NaN where invalid); false: valid points only (height
    #   1)
    point_cloud_organized: true
    # [live] 16/12 B per point instead of 32/16 B
    avoid_point_cloud_padding: false
    # [live] add the rgb field from the left image
    use_color: true
    # [live, 0..10000] nearest cloud point kept (m)
    min_depth: 0.0
    # [live, 0..10000] farthest cloud point kept (m, above min_depth); 0 = no limit
    max_depth: 0.0
    # [live] process every set even when nothing subscribes (bag runs); false = lazy: input
    #   subscriptions exist only while an output has a subscriber
    always_process: false
    # [live, 4..1000000000] largest input image (width x height, px): a larger one drops its set
    #   as too_large, a compressed one read from its header before any pixel is decoded (a
    #   decompression bomb); 40 MP fits 8K (8192x4320)
    max_image_pixels: 40000000
    # [static, 1..100] synchronizer queue per input topic
    queue_size: 5
    # [static] match stamps approximately (within the tolerance) instead of exactly
    approximate_sync: false
    # [static, 0..10] approximate sync: largest stamp spread of a set (s); 0 = unbounded
    approximate_sync_tolerance_seconds: 0.0
    # [static, raw | compressed] input transport, as stereo_image_proc: raw (Image on
    #   <side>/image_rect) or compressed (CompressedImage, jpeg / png, on
    #   <side>/image_rect/compressed)
    image_transport: raw
    # [static] subscribe and publish with the system default QoS instead of SensorDataQoS /
    #   reliable depth 10 and the qos_overrides parameters
    use_system_default_qos: false
    # [static] true: synchronize the two images by stamp and use the latest camera_info of each
    #   side (works without camera_info: disparity and occlusion only); false: synchronize all
    #   four topics by stamp, as stereo_image_proc
    cache_camera_info: true
    # QoS: subscriptions are SensorDataQoS, publishers reliable depth 10; override per topic:
    # qos_overrides./stereo/left/image_rect.subscription.reliability: reliable
