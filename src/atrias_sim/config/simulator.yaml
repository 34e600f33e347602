# The simulator node's parameters at their defaults (atrias_sim/simulator_node.py, PARAMETERS;
# a test holds the two equal). Copy, edit, and pass with
#   atrias run atrias_sim simulator_node --ros-args --params-file my_simulator.yaml
# SI units throughout (REP 103): metres, seconds.
atrias_simulator:
  ros__parameters:
    seed: 0                      # terrain, scenery and near-camera noise
    steps: 100                   # the walk ends, finished, after this many impacts
    step_length_min: 0.45        # the stones' spacing is drawn from [min, max] [m]
    step_length_max: 0.85
    control_period: 0.001        # [s]; a controller on another is refused before the first tick
    lockstep: true               # a tick waits for its command (deterministic); false: free-running
    command_timeout_s: 20.0      # wall time a tick waits for its command before the walk aborts
    resend_after_s: 0.5          # lockstep: the tick's state again if no command came by then
    real_time_factor: 1.0        # free-running only
    max_command_age_ticks: 50    # free-running: a late command is held; one older than this aborts the walk
    initial_stance_leg: left     # a controller on another is refused before the first tick
    # start once these nodes said they are ready (atrias_msgs/NodeReady); "" = at once
    wait_for_nodes: atrias_controller,atrias_step_length_estimator
    startup_timeout_s: 120.0
    background_texture: ""       # by name (textures.json); "" = drawn from the seed
    stone_texture: ""
    texture_pool: walk           # the pair's pool: walk (trained on), train (sod-6 adds it), held_out (never trained on)
    look_randomization: false    # each picture under a random photometric look, as in sod-6
    near_camera: true            # render and publish /camera/near/depth (and its camera_info) at each impact
    clock_period_s: 0.01         # /clock while a reader is matched
    tf_period_s: 0.01            # /tf of the moving frames (and at each impact); 0: impacts only
    video_path: ""               # the walk's MP4 (and its PNG strip); "" = none
    video_fps: 20
