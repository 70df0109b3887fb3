rosbag2_bagfile_information:
  version: 8
  storage_identifier: mcap
  duration:
    nanoseconds: 9967208946
  starting_time:
    nanoseconds_since_epoch: 1700000000000515300
  message_count: 1650
  topics_with_message_count:
  - topic_metadata:
      name: /wrist/pose
      type: geometry_msgs/msg/PoseStamped
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
    message_count: 300
  - topic_metadata:
      name: /head/image_raw
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
    message_count: 150
  - topic_metadata:
      name: /head/camera_info
      type: sensor_msgs/msg/CameraInfo
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275
    message_count: 150
  - topic_metadata:
      name: /head/depth/image_raw
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
    message_count: 150
  - topic_metadata:
      name: /head/gt/depth
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
    message_count: 150
  - topic_metadata:
      name: /wrist/image_raw
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
    message_count: 150
  - topic_metadata:
      name: /wrist/camera_info
      type: sensor_msgs/msg/CameraInfo
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275
    message_count: 150
  - topic_metadata:
      name: /wrist/depth/image_raw
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
    message_count: 150
  - topic_metadata:
      name: /wrist/gt/depth
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
    message_count: 150
  - topic_metadata:
      name: /gt/poses
      type: geometry_msgs/msg/PoseArray
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0
    message_count: 150
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - tabletop_rgbd_2cam.mcap
  files:
  - path: tabletop_rgbd_2cam.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000000000515300
    duration:
      nanoseconds: 9967208946
    message_count: 1650
  custom_data:
    gt_cameras: head,wrist
    generator: magp_ros bags/record_samples.py tabletop_rgbd_2cam seed=10
  ros_distro: jazzy
