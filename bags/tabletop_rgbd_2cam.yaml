# magp_node / magp_replay parameters for bags/tabletop_rgbd_2cam (written by bags/record_samples.py).
# head RGB-D (static, depth 16UC1 mm) + wrist RGB-D (moving, depth 32FC1 m, wrist/pose PoseStamped 30 Hz), 15 Hz, 10 s, tabletop seed 10
#   magp_replay bags/tabletop_rgbd_2cam -o out/tabletop_rgbd_2cam --params-file bags/tabletop_rgbd_2cam.yaml --eval
/**:
  ros__parameters:
    cameras: [head, wrist]
    image_topic: image_raw
    camera_info_topic: camera_info
    depth_topic: depth/image_raw
    pose_topic: pose
    world_frame: world
    slop: 0.03
    extrinsics:
      head: [0.0, -0.736043667, 1.715992774, -0.927583421, -0.0, 0.0, 0.373616109]
