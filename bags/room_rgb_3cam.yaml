# magp_node / magp_replay parameters for bags/room_rgb_3cam (written by bags/record_samples.py).
# three RGB-only cameras (cam1, cam2 fixed with extrinsics, cam3 moving, pose unknown), 3 Hz, 4 s, no depth, room seed 5
#   magp_replay bags/room_rgb_3cam -o out/room_rgb_3cam --params-file bags/room_rgb_3cam.yaml --eval
/**:
  ros__parameters:
    cameras: [cam1, cam2, cam3]
    image_topic: image_raw
    camera_info_topic: camera_info
    use_depth: false
    world_frame: world
    slop: 0.05
    extrinsics:
      cam1: [0.185963459, -3.622726697, 2.416086344, -0.836516304, 0.224143868, -0.129409523, 0.482962913]
      cam2: [3.109673324, -3.622726697, 2.416086344, -0.836516304, -0.224143868, 0.129409523, 0.482962913]
