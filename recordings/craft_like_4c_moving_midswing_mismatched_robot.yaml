# SIMULATED model error for craft_like_4c_moving_midswing.mcap: craft_like_4c_dynamic.yaml with relative errors {'inertia': 0.1, 'damping': 0.5}
# (value x (1 + error)). The recording comes from the exact robot; give this file to the estimator.
robot: {name: craft_like_4c_dynamic, base_frame: cdpr_base, platform_frame: cdpr_platform}
platform:
  mass: 7.515
  center_of_mass: [0.0, 0.0, 0.0]
  characteristic_length: 0.396
  inertia:
  - [0.08156280000000002, 0.0, 0.0]
  - [0.0, 0.08156280000000002, 0.0]
  - [0.0, 0.0, 0.10801560000000002]
cable_properties: {elastic_modulus: 45000000000.0, diameter: 0.0007, tension_min: 1.0, tension_max: 86.0,
  damping: 9.0}
cables:
- name: cable_1
  joint: winch_1
  exit_point: [2.12, 1.835, 2.76]
  anchor_point: [0.14, 0.14, 0.1]
  length_offset: 0.0
  length_per_unit: 1.0
- name: cable_2
  joint: winch_2
  exit_point: [-2.12, 1.835, 2.76]
  anchor_point: [-0.14, 0.14, 0.1]
  length_offset: 0.0
  length_per_unit: 1.0
- name: cable_3
  joint: winch_3
  exit_point: [-2.12, -1.835, 2.76]
  anchor_point: [-0.14, -0.14, 0.1]
  length_offset: 0.0
  length_per_unit: 1.0
- name: cable_4
  joint: winch_4
  exit_point: [2.12, -1.835, 2.76]
  anchor_point: [0.14, -0.14, 0.1]
  length_offset: 0.0
  length_per_unit: 1.0
imu:
  frame_id: cdpr_imu
  position: [0.05, -0.04, -0.08]
  orientation: [0.0, 0.0, 1.5707963267948966]
