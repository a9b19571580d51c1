rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 6304000000
  starting_time:
    nanoseconds_since_epoch: 1700000000000000000
  message_count: 3726
  topics_with_message_count:
  - topic_metadata:
      name: /camera/color/image_raw
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: []
      type_description_hash: ''
    message_count: 190
  - topic_metadata:
      name: /camera/depth/image_raw
      type: sensor_msgs/msg/Image
      serialization_format: cdr
      offered_qos_profiles: []
      type_description_hash: ''
    message_count: 190
  - topic_metadata:
      name: /camera/color/camera_info
      type: sensor_msgs/msg/CameraInfo
      serialization_format: cdr
      offered_qos_profiles: []
      type_description_hash: ''
    message_count: 190
  - topic_metadata:
      name: /tools/cauter/pose
      type: geometry_msgs/msg/PoseStamped
      serialization_format: cdr
      offered_qos_profiles: []
      type_description_hash: ''
    message_count: 789
  - topic_metadata:
      name: /tools/grasper/pose
      type: geometry_msgs/msg/PoseStamped
      serialization_format: cdr
      offered_qos_profiles: []
      type_description_hash: ''
    message_count: 789
  - topic_metadata:
      name: /tools/grasper/jaw
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles: []
      type_description_hash: ''
    message_count: 789
  - topic_metadata:
      name: /tools/cauter/cutting
      type: std_msgs/msg/Bool
      serialization_format: cdr
      offered_qos_profiles: []
      type_description_hash: ''
    message_count: 789
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - episode_000_0.mcap
  files:
  - path: episode_000_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000000000000000
    duration:
      nanoseconds: 6304000000
    message_count: 3726
  custom_data: null
  ros_distro: ''
