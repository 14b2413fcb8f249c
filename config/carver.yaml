# Parameters of carver_node:
#   ros2 run voxel_carving_ros carver_node --ros-args --params-file config/carver.yaml -p rig_file:=rig.yaml
# Every parameter, its range and whether it can change live: `voxel-carving params` (README table), or
# `ros2 param describe /voxel_carver <name>` on a running node. Values left out take their defaults;
# a key the node does not have is refused at start, naming the closest parameter.
voxel_carver:
  ros__parameters:
    rig_file: ""                  # the rig YAML (cameras, topics, extrinsics, volume): give it with -p rig_file:=...
    voxel_size: 0.0               # metres; 0 = volume's longest edge / resolution
    resolution: 128
    # volume_min: [-1.0, -1.0, 0.0]  # the working volume; left out = the rig file's volume
    # volume_max: [1.0, 1.0, 2.0]
    method: visual_hull           # visual_hull | voxel_coloring | space_carving | gvc
    outside: carve                # carve | keep (cameras that see only part of the volume)
    carve_votes: 1                # cameras that must see a voxel as background to carve it
    silhouettes: background       # masks | background | threshold | mask_topic
    background_dir: ""            # folder of <camera>.png empty-scene images; or call ~/capture_background
    background_frames: 10
    sync_slop: 0.0                # seconds; 0 = auto (a quarter of the fastest camera's frame period)
    camera_timeout: 1.0           # seconds
    degraded_mode: continue       # continue (carve with the cameras left) | wait
    queue_size: 10
    image_transport: raw          # raw | compressed
    image_reliability: auto       # auto (follow the publishers) | best_effort | reliable
    output_voxels: surface        # surface | all
    colour: true
    dynamic: true                 # photo methods: carve each frame set from the previous result
    publish_markers: true
    publish_silhouettes: false
    diagnostics_period: 1.0
