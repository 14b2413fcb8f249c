# Parameters of carver_node (ros2 run voxel_carving_ros carver_node --ros-args --params-file config/carver.yaml)
# Every parameter, its range and whether it can change live: `ros2 param describe /voxel_carver <name>`.
voxel_carver:
  ros__parameters:
    rig_file: rig.yaml            # cameras, topics, extrinsics (and intrinsics unless CameraInfo gives them)
    voxel_size: 0.0               # metres; 0 = volume's longest edge / resolution
    resolution: 128
    volume_min: [-1.0, -1.0, 0.0] # remove both to use the rig file's volume
    volume_max: [1.0, 1.0, 2.0]
    method: visual_hull
    outside: carve                # carve | keep (cameras that see only part of the volume)
    silhouettes: background       # masks | background | threshold | mask_topic
    background_dir: ""            # folder of <camera>.png empty-scene images; or call ~/capture_background
    background_frames: 10
    sync_slop: 0.010              # seconds; keep below half the frame period
    camera_timeout: 1.0           # seconds
    degraded_mode: continue       # continue (carve with the cameras left) | wait
    queue_size: 10
    image_transport: raw          # raw | compressed
    image_reliability: best_effort
    output_voxels: surface        # surface | all
    colour: true
    publish_markers: true
    publish_silhouettes: false
    diagnostics_period: 1.0
