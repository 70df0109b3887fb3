# magp_node defaults (every parameter, with its default value). Use with
#   ros2 run magp_ros magp_node --ros-args --params-file config/magp.yaml
#   magp_replay INPUT -o OUTPUT --params-file config/magp.yaml
# Descriptions: README "Parameters", or `ros2 param describe /magp_node <name>`.
/**:
  ros__parameters:
    cameras: [camera]             # camera namespaces, in output order
    image_topic: image_raw        # relative to each camera namespace
    camera_info_topic: camera_info
    depth_topic: depth/image_raw  # 16UC1 mm or 32FC1 m, registered to the colour image
    image_transport: raw          # raw | compressed (image_topic + /compressed)
    depth_transport: raw          # raw | compressedDepth (depth_topic + /compressedDepth)
    use_depth: true
    use_camera_info: true
    pose_topic: ""                # e.g. pose (geometry_msgs/PoseStamped); "" = off
    world_frame: world
    slop: 0.03                    # s
    min_frame_period: 0.0         # s; 0 = wait for the next frame to close a set
    max_rate: 0.0                 # Hz; 0 = as fast as the model runs
    queue_depth: 2                # sets waiting for the model; 1 = only the newest
    sets_in_flight: 0             # sets the model works on at once; 0 = 2 with a core to spare
    resolution: 0                 # model input width (px); 0 = the model's default
    weights: ""                   # "" = shipped weights
    device: cpu
    num_threads: 0                # 0 = every core but one (at least one)
    cloud_stride: 2               # magp/points: every 2nd pixel in x and y; 1 = all
    publish_tokens: true
    output_reliability: reliable  # reliable | best_effort
    # Camera optical frame in world_frame, x y z qx qy qz qw (m), one per camera; not set =
    # predicted by the model.
    # extrinsics:
    #   camera: [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    # A camera whose transport differs from image_transport / depth_transport:
    # image_transport.camera: compressed
    # depth_transport.camera: compressedDepth
