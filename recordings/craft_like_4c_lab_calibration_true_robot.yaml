# SIMULATED "true" robot of craft_like_4c_lab_calibration.mcap: the nominal craft_like_4c.yaml
# perturbed with seed 3 and 1-sigma tolerances {'exit_point': 0.005, 'anchor_point': 0.002, 'length_offset': 0.005, 'length_per_unit': 0.005, 'center_of_mass': 0.005, 'mass': 0.01, 'stiffness_factor': 0.1}.
# Not a measured robot.
robot: {name: craft_like_4c, base_frame: cdpr_base, platform_frame: cdpr_platform}
platform:
  mass: 7.56535834226536
  center_of_mass: [0.00441269483728242, 0.0029017500809544955, 0.00045758351641176097]
  characteristic_length: 0.396
cable_properties: {elastic_modulus: 32273269619.20307, diameter: 0.0007, tension_min: 1.0, tension_max: 86.0}
cables:
- name: cable_1
  joint: winch_1
  exit_point: [2.130204595606926, 1.822221674843429, 2.762090494233629]
  anchor_point: [0.13886446078774414, 0.13909470141577912, 0.09956880567382047]
  length_offset: -0.010099930645736254
  length_per_unit: 0.9988403381117791
- name: cable_2
  joint: winch_2
  exit_point: [-2.124326065381375, 1.8516149975832243, 2.7611289330661393]
  anchor_point: [-0.1407052615886832, 0.1394374251636973, 0.0986639073077821]
  length_offset: -0.005275752756025607
  length_per_unit: 0.9980459951138267
- name: cable_3
  joint: winch_3
  exit_point: [-2.1175902730574663, -1.836192768032867, 2.7647887935147986]
  anchor_point: [-0.14039960425813316, -0.13995148086984668, 0.10309164170242563]
  length_offset: 0.0027255276134382227
  length_per_unit: 0.9974738563219299
- name: cable_4
  joint: winch_4
  exit_point: [2.1190858051270114, -1.8322973743412259, 2.769675440170494]
  anchor_point: [0.13946075934531618, -0.14048711735815822, 0.10200462720255139]
  length_offset: -0.004432299715802936
  length_per_unit: 0.9985413988378007
