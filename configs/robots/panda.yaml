# Franka Emika Panda from example-robot-data 6.0.0 (paths relative to its robots folder).
name: panda
urdf: panda_description/urdf/panda.urdf
srdf: panda_description/srdf/panda.srdf
arm_joints: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7]
# The fingers are locked out of the reduced model, open (each finger 0.04 m from the centre).
locked_joints: {panda_finger_joint1: 0.04, panda_finger_joint2: 0.04}
# URDF frame between the fingertips: panda_hand + (0, 0, 0.1034) m, z out of the hand.
ee_frame: panda_hand_tcp
# SRDF group_state "default" (the ready pose) for the arm joints [rad].
q_start: [0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398]
# Franka's published joint limits (Franka Control Interface docs, "Robot and interface specifications").
v_max: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]        # [rad/s]
a_max: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]              # [rad/s^2]
j_max: [7500, 3750, 5000, 6250, 7500, 10000, 10000]           # [rad/s^3]
