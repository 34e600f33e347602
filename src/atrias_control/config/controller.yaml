# The gait-library controller node's parameters at their defaults
# (atrias_control/controller_node.py, PARAMETERS; a test holds the two equal). Copy, edit, and pass with
#   atrias run atrias_control controller_node --ros-args --params-file my_controller.yaml
atrias_controller:
  ros__parameters:
    mode: perception             # walk on the estimate; truth: on the ground truth (the paper's baseline)
    control_period: 0.001        # [s]; the simulator's (it refuses to start otherwise)
    estimate_timeout_s: 2.0      # wall time a step waits for its step length before a retake
    max_retakes: 2               # then the walk ends before the step, reason "no estimate"
    estimate_durability: transient_local  # volatile for an estimator that keeps no history
    footstep_correction: true
    initial_stance_leg: left     # the simulator's (it refuses to start otherwise)
    provisional_start: false     # free-running: start on the last step length, switch when the estimate comes
    policy_ticks: 8              # lockstep: the law and its gain held this many ticks (1: every tick)
