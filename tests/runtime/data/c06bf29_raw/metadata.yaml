rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 100000000
  files:
  - duration:
      nanoseconds: 100000000
    message_count: 20
    path: c06bf29_raw.mcap
    starting_time:
      nanoseconds_since_epoch: 1000
  message_count: 20
  relative_file_paths:
  - c06bf29_raw.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 2
    topic_metadata:
      name: /camera/image_raw
      offered_qos_profiles: ''
      serialization_format: cdr
      type: sensor_msgs/msg/Image
      type_description_hash: 
        RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
  - message_count: 2
    topic_metadata:
      name: /camera/camera_info
      offered_qos_profiles: ''
      serialization_format: cdr
      type: sensor_msgs/msg/CameraInfo
      type_description_hash: 
        RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275
  - message_count: 2
    topic_metadata:
      name: /joint_states
      offered_qos_profiles: ''
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 2
    topic_metadata:
      name: /camera/pose
      offered_qos_profiles: ''
      serialization_format: cdr
      type: geometry_msgs/msg/PoseStamped
      type_description_hash: 
        RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
  - message_count: 2
    topic_metadata:
      name: /lapctl/instrument_pose
      offered_qos_profiles: ''
      serialization_format: cdr
      type: geometry_msgs/msg/PoseStamped
      type_description_hash: 
        RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
  - message_count: 2
    topic_metadata:
      name: /lapctl/estimate
      offered_qos_profiles: ''
      serialization_format: cdr
      type: lapctl_msgs/msg/Estimate
      type_description_hash: 
        RIHS01_48a7f5d0769c1e9db730ebdc0ef26d07b9bb1c9e589fef7511c74422153f9f5b
  - message_count: 2
    topic_metadata:
      name: /lapctl/decision
      offered_qos_profiles: ''
      serialization_format: cdr
      type: lapctl_msgs/msg/Decision
      type_description_hash: 
        RIHS01_1136134bdc700aed886ebeb9bd9dcd3ddf58425a1b03c9528a7156991a7c8297
  - message_count: 2
    topic_metadata:
      name: /lapctl/action
      offered_qos_profiles: ''
      serialization_format: cdr
      type: lapctl_msgs/msg/Action
      type_description_hash: 
        RIHS01_975e15230f896dfe0c513fe7cb0fbd4b21c33884fbea052947808ab46d6d9a3a
  - message_count: 2
    topic_metadata:
      name: /lapctl/ground_truth
      offered_qos_profiles: ''
      serialization_format: cdr
      type: lapctl_msgs/msg/GroundTruth
      type_description_hash: 
        RIHS01_34b261c6c14f3b84083604ced09ce4d3002e37f775f512df0ee41d04e09bcca0
  - message_count: 2
    topic_metadata:
      name: /lapctl/joint_targets
      offered_qos_profiles: ''
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  version: 8
