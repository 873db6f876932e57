# A deliberately non-symmetric suspended robot used by the tests: 3 cables
# (so m != 4 and the platform keeps 3 uncontrolled degrees of freedom),
# irregular exit and anchor points, per-cable material overrides, a centre of
# mass away from P, and an encoder model in radians (drum radius 0.05 m).
# Not a real machine.
robot:
  name: asymmetric_3c
  base_frame: test_base
  platform_frame: test_platform
platform:
  mass: 4.2
  center_of_mass: [0.01, -0.015, -0.04]
cable_properties:
  elastic_modulus: 60.0e9
  diameter: 1.0e-3
  tension_min: 0.5
  tension_max: 120.0
cables:
  - name: north
    joint: drum_north
    exit_point: [0.3, 2.1, 3.0]
    anchor_point: [0.02, 0.16, 0.08]
    length_offset: 0.2
    length_per_unit: 0.05
  - name: south_west
    joint: drum_south_west
    exit_point: [-1.9, -1.2, 2.8]
    anchor_point: [-0.15, -0.09, 0.07]
    length_offset: 0.1
    length_per_unit: 0.05
    elastic_modulus: 45.0e9
  - name: south_east
    joint: drum_south_east
    exit_point: [1.7, -1.5, 3.2]
    anchor_point: [0.12, -0.11, 0.09]
    diameter: 1.2e-3
