# Test robot: the CRAFT-like frame and platform with three swivel pulleys of
# different radii and tilted axes, and one straight cable (cable_4). Not a
# real robot: it exercises every term of the pulley model (tilted swivel
# axes, unequal radii, a mix of pulley and straight cables).
robot:
  name: mixed_pulley_4c
  base_frame: cdpr_base
  platform_frame: cdpr_platform
platform:
  mass: 7.515
  center_of_mass: [0.01, -0.005, -0.02]
  characteristic_length: 0.396
cable_properties:
  elastic_modulus: 45.0e9
  diameter: 0.7e-3
  tension_min: 1.0
  tension_max: 86.0
cables:
  - name: cable_1
    joint: winch_1
    exit_point: [2.12, 1.835, 2.76]
    anchor_point: [0.14, 0.14, 0.10]
    pulley:
      radius: 0.02
      axis: [0.2, 0.1, 1.0]
  - name: cable_2
    joint: winch_2
    exit_point: [-2.12, 1.835, 2.76]
    anchor_point: [-0.14, 0.14, 0.10]
    pulley:
      radius: 0.03
      axis: [-0.3, 0.25, 1.0]
  - name: cable_3
    joint: winch_3
    exit_point: [-2.12, -1.835, 2.76]
    anchor_point: [-0.14, -0.14, 0.10]
    pulley:
      radius: 0.045
      axis: [0.1, -0.4, -1.0]
  - name: cable_4
    joint: winch_4
    exit_point: [2.12, -1.835, 2.76]
    anchor_point: [0.14, -0.14, 0.10]
