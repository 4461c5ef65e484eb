# Universal Robots UR5 (CB3) from example-robot-data 6.0.0 (paths relative to its robots folder).
name: ur5
urdf: ur_description/urdf/ur5_robot.urdf
srdf: ur_description/srdf/ur5.srdf
arm_joints: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint, wrist_2_joint, wrist_3_joint]
locked_joints: {}
# URDF tool flange frame (ROS-Industrial convention, z out of the flange); no gripper mounted.
ee_frame: tool0
# An elbow-up pose with the flange pointing down over the table [rad].
q_start: [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]
# Velocity: UR5 datasheet, 180 deg/s on every joint (the URDF states 3.15 / 3.2 rad/s).
# UR publishes no acceleration or jerk limits; these are this project's conservative choices,
# close to the teach pendant's default maximum joint acceleration.
v_max: [3.14, 3.14, 3.14, 3.14, 3.14, 3.14]      # [rad/s]
a_max: [8.0, 8.0, 8.0, 8.0, 8.0, 8.0]            # [rad/s^2]
j_max: [2000, 2000, 2000, 2000, 2000, 2000]      # [rad/s^3]
