members: [distilled_seed0, ../default/label_styles_seed0]
experts:
  anti_uav: [distilled_seed0]
  label_styles: [../default/label_styles_seed0]
