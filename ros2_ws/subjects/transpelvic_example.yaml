# Example transpelvic prosthesis on today's subject (de Leva male, 75 kg, 1.75 m), lighter than the
# intact limb. Where each number comes from:
#   * shank mass: S. A. Hale, "Analysis of the swing phase dynamics and muscular effort of the above-knee
#     amputee for varying prosthetic shank loads", Prosthetics and Orthotics International 14(3):125-135,
#     1990: the unloaded prosthetic shank of six above-knee amputees weighed on average 39.1 % of their
#     sound shank. Applied to the model's intact shank + foot (4.275 kg): 0.391 x 4.275 = 1.6715 kg.
#   * shank centre of mass and inertia: NOT from a source. The intact shank + foot's centre of mass
#     (0.2526 m below the knee) and radii of gyration are kept, so the inertia scales with the mass
#     (0.391 x [0.08686, 0.08808, 0.01112] kg m^2). Replace them with measured values of your device.
#   * thigh-socket: no attributable figure was found for a transpelvic socket + hip joint + thigh pylon,
#     so the intact thigh is kept (the file's default).
# Frames: link frame of the left knee (x forward, y left, z up along the shank); inertia about the COM.
name: transpelvic_example
sex: male
body_mass_kg: 75.0
height_m: 1.75
prosthesis:
  thigh_socket: intact
  shank:
    mass_kg: 1.671525
    com_m: [0.0, 0.0, -0.2526192]
    inertia_kg_m2:
      - [0.03396120, 0.0, 0.0]
      - [0.0, 0.03443778, 0.0]
      - [0.0, 0.0, 0.004349639]
    source: "mass: Hale (1990) POI 14(3):125-135, unloaded prosthetic shank = 39.1 % of sound shank; COM and radii of gyration: the intact shank + foot (assumption)"
source: "see the comments at the top of this file"
