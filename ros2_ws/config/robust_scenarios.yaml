# Scenario file of bmi-tune --robust (bmi_tuner.robust_biped.load_scenarios); these are the defaults.
# weights: per channel (biped_core.disturbances.CHANNEL_NAMES) or per kind (imu_bias, torque); 0 drops a
# channel. Each channel is normalized by its study level (2 cm, 40 % / 30 % mass, 2 deg, 5 N m).
weights: {ground_0: 1.0, ground_1: 1.0, prosthesis_mass: 1.0, human_mass: 1.0, imu_bias: 1.0, torque: 1.0}
skip_first_stride: true          # count the response from the stride after the disturbance lands
max_decoupling_condition: 100.0  # bound on cond(L_i Gamma_i(theta)) along the orbit
rho_max: 0.5
max_iter: 12
trust_radius: 0.05
