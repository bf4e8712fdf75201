rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 10575168036
  files:
  - duration:
      nanoseconds: 10575168036
    message_count: 356
    path: general_tracking_moving_head_mcap.mcap
    starting_time:
      nanoseconds_since_epoch: 1403024514113377079
  message_count: 356
  relative_file_paths:
  - general_tracking_moving_head_mcap.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1403024514113377079
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 115
    topic_metadata:
      name: /tf
      offered_qos_profiles: []
      serialization_format: cdr
      type: tf2_msgs/msg/TFMessage
      type_description_hash: 
        RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087
  - message_count: 104
    topic_metadata:
      name: /odom
      offered_qos_profiles: []
      serialization_format: cdr
      type: nav_msgs/msg/Odometry
      type_description_hash: 
        RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0
  - message_count: 75
    topic_metadata:
      name: /scan
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/LaserScan
      type_description_hash: 
        RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828
  - message_count: 62
    topic_metadata:
      name: /ground_truth_people_tracks
      offered_qos_profiles: []
      serialization_format: cdr
      type: leg_tracker/msg/Person
      type_description_hash: 
        RIHS01_a8194dfbcc861e7030fea4c3b2e16c2257f8b0bc29c2769c4fbcbee85f47a6b4
  version: 9
