# Initial gains xi0 of both controllers (biped_core.gains.initial_gains): the human's stance hip keeps
# the torso upright (torso roll, pitch, knee) and its swing hip places the thigh (absolute thigh roll,
# pitch, knee); the prosthesis tracks its own joints. Load with --ros-args --params-file, biped-run
# --gains FILE, or set on a running node with ros2_ws/set_gains.sh NODE FILE. Matrices are row-major
# double arrays.
/human_controller:
  ros__parameters:
    k0: 900.0
    k1: 60.0
    right_stance.H: [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    left_stance.H: [0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
/prosthesis_controller:
  ros__parameters:
    k0: 900.0
    k1: 60.0
    right_stance.H: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    right_stance.H_imu: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    left_stance.H: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    left_stance.H_imu: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
