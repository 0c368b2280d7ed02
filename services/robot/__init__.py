"""The robot side: `sesa robot`, the exported policy driving a ROS 2 robot over Zenoh (runtime.py), and
`sesa sim-robot`, the PyBullet env as such a robot on the same topics (sim_robot.py); ros.py holds the
messages (CDR through rosbags) and their Zenoh keys."""
