rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 90984843691
  files:
  - duration:
      nanoseconds: 45503218258
    message_count: 4830
    path: rosbag2_2024_05_14-14_31_05_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1715689865115074787
  - duration:
      nanoseconds: 45471428373
    message_count: 4829
    path: rosbag2_2024_05_14-14_31_05_1.mcap
    starting_time:
      nanoseconds_since_epoch: 1715689910628490105
  message_count: 9659
  relative_file_paths:
  - rosbag2_2024_05_14-14_31_05_0.mcap
  - rosbag2_2024_05_14-14_31_05_1.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1715689865115074787
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 364
    topic_metadata:
      name: /biosensors/empatica_e4/st
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Float32
      type_description_hash: RIHS01_7170d3d8f841f7be3172ce5f4f59f3a4d7f63b0447e8b33327601ad64d83d6e2
  - message_count: 5824
    topic_metadata:
      name: /biosensors/empatica_e4/bvp
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Float32
      type_description_hash: RIHS01_7170d3d8f841f7be3172ce5f4f59f3a4d7f63b0447e8b33327601ad64d83d6e2
  - message_count: 364
    topic_metadata:
      name: /biosensors/empatica_e4/gsr
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Float32
      type_description_hash: RIHS01_7170d3d8f841f7be3172ce5f4f59f3a4d7f63b0447e8b33327601ad64d83d6e2
  - message_count: 2912
    topic_metadata:
      name: /biosensors/empatica_e4/acc
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Float32MultiArray
      type_description_hash: RIHS01_0599f6f85b4bfca379873a0b4375a0aca022156bd2d7021275d116ed1fa8bfe0
  - message_count: 3
    topic_metadata:
      name: /rosout
      offered_qos_profiles: []
      serialization_format: cdr
      type: rcl_interfaces/msg/Log
      type_description_hash: RIHS01_e28ce254ca8abc06abf92773b74602cdbf116ed34fbaf294fb9f81da9f318eac
  - message_count: 108
    topic_metadata:
      name: /biosensors/empatica_e4/ibi
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Float32
      type_description_hash: RIHS01_7170d3d8f841f7be3172ce5f4f59f3a4d7f63b0447e8b33327601ad64d83d6e2
  - message_count: 81
    topic_metadata:
      name: /biosensors/empatica_e4/hr
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Float32
      type_description_hash: RIHS01_7170d3d8f841f7be3172ce5f4f59f3a4d7f63b0447e8b33327601ad64d83d6e2
  - message_count: 3
    topic_metadata:
      name: /biosensors/empatica_e4/tag
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Empty
      type_description_hash: RIHS01_20b625256f32d5dbc0d04fee44f43c41e51c70d3502f84b4a08e7a9c26a96312
  version: 9
