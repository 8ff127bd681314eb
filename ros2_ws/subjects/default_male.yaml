# Today's subject: the model every shipped gait and gain file was made for.
# de Leva (1996) male table scaled to 75 kg and 1.75 m; the prosthetic (left) leg has the mass and
# inertia of the intact leg, as in the paper. Builds exactly today's model (tests/biped_core/test_subject.py).
name: default_male_75kg_1p75m
sex: male
body_mass_kg: 75.0
height_m: 1.75
prosthesis:
  thigh_socket: intact
  shank: intact
source: "today's model: de Leva (1996) male, scaled to 75 kg, 1.75 m; prosthesis = intact leg"
