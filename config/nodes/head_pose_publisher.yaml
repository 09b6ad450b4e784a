# Defaults of the head_pose_publisher node; load with
#   ros2 run robot_impedance head_pose_publisher --ros-args --params-file config/nodes/head_pose_publisher.yaml
head_pose_publisher:
  ros__parameters:
    source: trajectory            # trajectory | csv | relay (read-only)
    trajectory: seed2_approach    # YAML waypoints: a name in config/heads or a path (read-only)
    csv: ''                       # CSV t,x,y,z[,qx,qy,qz,qw]: a path or a name in config/heads (read-only)
    relay_topic: head_tracker/pose  # relay: the tracker's PoseStamped topic (read-only)
    restamp: false                # relay: true = stamp with the node clock at arrival
    accept_frames: ['']           # relay: frames republished as frame_id untransformed ('' = empty frame_id)
    rate: 50.0                    # Hz (node clock), in [0.1, 1000]; trajectory and csv
    frame_id: world               # frame of head_pose (read-only)
    t0: -1.0                      # s, node-clock time of trajectory time 0; < 0: the first clock value (read-only)
    loop: false                   # loop the trajectory (must be closed) (read-only)
    status_period: 0.5            # s, wall
