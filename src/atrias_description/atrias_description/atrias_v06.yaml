# Planar ATRIAS, parameter set v06 (Grizzle lab model, springs removed; D. Da, 2015-07-10).
# The single source of truth for the robot: the CasADi dynamics, the gait optimizer, the
# controller, the reference simulator and the generated MuJoCo MJCF all read this file.
# Source: ../shared/spec/atrias_reference.md section 1. SI units.
name: atrias_planar_v06
gravity: 9.81

# Four-bar leg. Link 1 (shin upper link) and link 2 (thigh) hinge at the hip; link 3
# (four-bar link) hinges on link 1 at L1 and stays parallel to link 2; link 4 (lower leg)
# hinges on link 2 at the knee (L2) and stays parallel to link 1. The toe is L4 down link 4.
links:
  # length [m], mass [kg], inertia about COM [kg m^2], COM along link / lateral [m]
  link1: {length: 0.40, mass: 0.7671, inertia: 0.0628,  com_along: 0.1435, com_lateral: 0.0253}
  link2: {length: 0.50, mass: 0.7555, inertia: 0.0709,  com_along: 0.1822, com_lateral: -0.0157}
  link3: {length: 0.50, mass: 0.6460, inertia: 0.0176,  com_along: 0.1137, com_lateral: 0.0014}
  link4: {length: 0.55, mass: 0.6400, inertia: 0.07196, com_along: 0.4900, com_lateral: 0.00017}

# Hip (both hip shafts lumped at the hip joint, rotating with the torso).
hip: {mass: 31.68, inertia: 0.21582}

# Torso: COM above the hip along the torso axis, lateral offset, inertia about COM.
torso: {mass: 24.3106, length: 0.58, com_along: 0.3024, com_lateral: -0.0181, inertia: 1.969}

motor:
  gear_ratio: 50.0          # harmonic drive, joint torque = 50 x motor torque
  rotor_inertia: 7.0e-4     # rotor, reflected as rotor_inertia * gear_ratio^2 = 1.75 kg m^2
  gear_inertia: 2.85377e-3  # gear output inertia, rotates with its link
  torque_limit: 7.0         # motor side [N m] (paper Table I)
  joint_speed_limit: 10.0   # joint side [rad/s]

# Rigid-model limits used by the gait optimizer (paper Table I + reference section 3).
limits:
  knee_min_deg: 35.0        # q_b - q_a
  knee_max_deg: 100.0
  motor_angle_min_deg: 100.0
  motor_angle_max_deg: 260.0
  torso_pitch_max_deg: 2.0
  impact_impulse_max: 15.0  # [N s]
  friction_coefficient: 0.6 # |Fx| <= mu Fz
  vertical_grf_min: 200.0   # [N]
  mid_step_clearance: 0.10  # swing toe height at s = 0.5 [m]
  touchdown_speed_min: -2.0 # swing toe vertical speed at impact [m/s]

# Planar model width (only used to place the legs in the MuJoCo model; not in the dynamics).
hip_half_width: 0.16

# Torso camera (ZED-like monocular view), mounted on a short boom ahead of the hip so that at
# foot impact the camera sits -0.10..0.20 m ahead of the new stance toe over 0.45-0.85 m steps,
# the range the Synthetic Outdoor Dataset randomizes (see docs/choices.md).
camera:
  forward: 0.35          # ahead of the hip along the torso x axis [m]
  up: 0.20               # above the hip along the torso axis [m]
  pitch_down_deg: 50.0   # optical axis below the horizontal (docs/choices.md: why 50)
  fovy_deg: 60.0         # vertical field of view of the 223 x 223 render
  render_size: 223       # square render [px], then cropped left/right
  crop_fraction: 0.1659  # each side: 223 - 2 * 37 = 149 px wide (the paper's "15 %")

# Near depth camera (session 19): the torso camera's 50 deg pitch leaves the stones of short steps
# below its picture (docs/choices.md, the blind zone). A second camera at the boom's tip, pitched
# steeply down, sees the stance stone's front edge and the next one after a 0.30-0.55 m step. It is
# a depth camera (a RealSense-like sensor); its noise model is what the walks read through.
near_camera:
  forward: 0.35          # ahead of the hip along the torso x axis [m]
  up: 0.17               # above the hip along the torso axis [m] (3 cm under the torso camera)
  pitch_down_deg: 75.0   # optical axis below the horizontal
  fovy_deg: 60.0         # vertical and horizontal field of view (square image)
  image_size: 128        # square depth image [px]
  noise_base_m: 0.002    # depth noise std = base + per_m2 x depth^2 [m]
  noise_per_m2: 0.004
  dropout: 0.02          # share of pixels with no depth (NaN), drawn per picture
