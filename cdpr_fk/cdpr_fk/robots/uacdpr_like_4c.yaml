# A 4-cable under-actuated suspended CDPR like UNIBO's (swivel pulleys, load cells, an
# inclinometer on the platform, nearly horizontal cables). NOT a published geometry: every
# number below is our ASSUMPTION, chosen from the few facts issue 16 states (four winches at
# the top corners of a 2.1 x 2.3 m frame at 1.84 m, 30 mm swivel pulleys, a 13 kg platform
# whose centre of mass is 0.17 m above P) and from what such a robot needs to be stable.
#
# Base frame: origin at the centre of the floor under the frame, x along the 2.1 m side, y
# along the 2.3 m side, z up. Exit points a_i: the top corners (+-1.05, +-1.15, 1.84) m, the
# point where the cable meets its swivel pulley on the swivel axis.
#
# Swivel pulleys: radius 30 mm (axle to cable centreline; "30 mm pulleys" read as the radius).
# Axes vertical, pointing DOWN [0, 0, -1]: the winch sits on top of the frame corner and its
# cable drops vertically into the pulley, which swivels about that vertical line, wraps the
# cable by 90 deg minus the cable's angle below the horizontal and sends it toward the platform.
#
# Platform: a box 0.28 x 0.30 m in plan, 0.25 m high. P (the platform frame origin, what is
# reported) is the centre of its bottom face; the centre of mass is 0.17 m above P. The anchor
# points b_i are the four top corners, 0.25 m above P, i.e. 0.08 m ABOVE the centre of mass:
# the platform hangs from its top like a basket. With the centre of mass above P this is what
# makes the working poses stable equilibria (energy Hessian positive definite): over a grid of
# 150 poses of the working box below (yaw 0) the smallest Hessian eigenvalue is >= 27.7 (60.2
# at the centre, z 1.2 m). With the anchors at the height of P (b_z = 0) it would be 10.4 at
# the centre, and from level starts the simulator finds tilted equilibria (74-163 deg) at 112
# of the 150 poses. Unstable upside-down equilibria exist for the same cable lengths as the
# working poses (e.g. P 0.85 m higher, the platform turned over), as on the real robot.
#
# In plan the anchors lie almost on the lines from the centre to the frame corners (47.0 vs
# 47.6 deg): each cable passes ~2 mm from the platform's vertical axis, so the yaw and the split
# of the weight between the two diagonals are ill-conditioned with gravity alone, as issue 16
# says of this kind of robot: millimetres of length error move tens of newtons between them.
#
# Working poses: P at z 1.05..1.30 m within +-0.35 m of the centre: the anchor points are
# 0.29..0.54 m below the exit points, ~1.3 m away in plan, so the cables run 9..29 deg below
# the horizontal (nearly flat) and carry 1.1..7.2 times the platform's weight shared by four
# (36..228 N). Figures: bench/uacdpr_workspace.py (bench/results/uacdpr_workspace.json).
#
# Cables: braided UHMWPE (Dyneema-like), 2.0 mm, apparent modulus 30 GPa under working load
# (assumed; a polymer cable's modulus depends on load and age). Tensions 5..400 N: 5 N is the
# least tension a winch controller keeps, 400 N the load cells' range (assumed).
# Load cells: one per cable, nominal gain 1 and offset 0 (what an uncalibrated user assumes).
# Inclinometer: a dual-axis MEMS inclinometer on the top plate, its x axis along the
# platform's y axis (mounted turned by +90 deg about z).
robot:
  name: uacdpr_like_4c
  base_frame: cdpr_base
  platform_frame: cdpr_platform
platform:
  mass: 13.0                       # kg (issue 16)
  center_of_mass: [0.0, 0.0, 0.17]  # m, platform frame: 0.17 m above P (issue 16)
cable_properties:
  elastic_modulus: 30.0e9          # Pa, apparent modulus of the braided polymer cable (assumed)
  diameter: 2.0e-3                 # m (assumed)
  tension_min: 5.0                 # N (assumed)
  tension_max: 400.0               # N (assumed: load-cell range)
  load_cell_gain: 1.0              # measured = gain * t + offset (nominal)
  load_cell_offset: 0.0            # N (nominal)
imu:
  frame_id: inclinometer_link
  position: [0.06, -0.04, 0.25]    # m, platform frame: on the top plate
  orientation: [0.0, 0.0, 1.5707963267948966]  # rad [roll, pitch, yaw]: x axis along platform y
cables:
  - name: cable_1
    joint: winch_1
    exit_point: [1.05, 1.15, 1.84]
    anchor_point: [0.14, 0.15, 0.25]
    length_offset: 0.0
    length_per_unit: 1.0
    pulley:
      radius: 0.030                # m (assumed, see above)
      axis: [0.0, 0.0, -1.0]       # vertical: the cable drops into the pulley from the winch
  - name: cable_2
    joint: winch_2
    exit_point: [-1.05, 1.15, 1.84]
    anchor_point: [-0.14, 0.15, 0.25]
    length_offset: 0.0
    length_per_unit: 1.0
    pulley:
      radius: 0.030
      axis: [0.0, 0.0, -1.0]
  - name: cable_3
    joint: winch_3
    exit_point: [-1.05, -1.15, 1.84]
    anchor_point: [-0.14, -0.15, 0.25]
    length_offset: 0.0
    length_per_unit: 1.0
    pulley:
      radius: 0.030
      axis: [0.0, 0.0, -1.0]
  - name: cable_4
    joint: winch_4
    exit_point: [1.05, -1.15, 1.84]
    anchor_point: [0.14, -0.15, 0.25]
    length_offset: 0.0
    length_per_unit: 1.0
    pulley:
      radius: 0.030
      axis: [0.0, 0.0, -1.0]
