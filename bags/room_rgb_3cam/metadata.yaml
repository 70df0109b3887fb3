rosbag2_bagfile_information:
  version: 8
  storage_identifier: mcap
  duration:
    nanoseconds: 3687680057
  starting_time:
    nanoseconds_since_epoch: 1700000000006704733
  message_count: 120
  topics_with_message_count:
  - topic_metadata:
      name: /cam1/image_raw
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
    message_count: 12
  - topic_metadata:
      name: /cam1/camera_info
      type: sensor_msgs/msg/CameraInfo
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275
    message_count: 12
  - topic_metadata:
      name: /cam1/gt/depth
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
    message_count: 12
  - topic_metadata:
      name: /cam2/image_raw
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
    message_count: 12
  - topic_metadata:
      name: /cam2/camera_info
      type: sensor_msgs/msg/CameraInfo
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275
    message_count: 12
  - topic_metadata:
      name: /cam3/image_raw
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
    message_count: 12
  - topic_metadata:
      name: /cam2/gt/depth
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
    message_count: 12
  - topic_metadata:
      name: /cam3/camera_info
      type: sensor_msgs/msg/CameraInfo
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275
    message_count: 12
  - topic_metadata:
      name: /cam3/gt/depth
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
    message_count: 12
  - topic_metadata:
      name: /gt/poses
      type: geometry_msgs/msg/PoseArray
      serialization_format: cdr
      offered_qos_profiles: ''
      type_description_hash: RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0
    message_count: 12
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - room_rgb_3cam.mcap
  files:
  - path: room_rgb_3cam.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000000006704733
    duration:
      nanoseconds: 3687680057
    message_count: 120
  custom_data:
    gt_cameras: cam1,cam2,cam3
    generator: magp_ros bags/record_samples.py room_rgb_3cam seed=5
  ros_distro: jazzy
