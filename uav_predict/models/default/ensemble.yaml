members: [seed0, seed1, seed2, label_styles_seed0]
experts:
  anti_uav: [seed0, seed1, seed2]
  label_styles: [label_styles_seed0]
