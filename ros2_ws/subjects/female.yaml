# A female subject: de Leva (1996) Table 4 female columns, scaled to the table's own reference subject
# (61.9 kg, 1.735 m), with intact legs (symmetric). The female table is in
# src/biped_core/data/de_leva_1996.json under "female".
name: female_61p9kg_1p735m
sex: female
body_mass_kg: 61.9
height_m: 1.735
prosthesis:
  thigh_socket: intact
  shank: intact
source: "de Leva (1996) Table 4 female reference subject (61.9 kg, 1.735 m); intact legs"
