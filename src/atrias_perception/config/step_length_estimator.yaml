# The step-length estimator node's parameters at their defaults
# (atrias_perception/estimator_node.py, PARAMETERS; a test holds the two equal). Copy, edit, and pass with
#   atrias run atrias_perception step_length_estimator --ros-args --params-file my_estimator.yaml
atrias_step_length_estimator:
  ros__parameters:
    # networks: a path, or a file name in the package's weights/ folder; "" = none
    weights: coord_pitch_more7_cnn_112x75.pt         # camera -> next stone (declines what it cannot read)
    seeing_weights: ""                               # in-view and next-but-one heads on its trunk
    second_look_weights: second_look_walk_cnn_112x75.pt  # camera -> the stone after the next
    third_look_weights: ""                           # camera -> the one after that
    fusion: looks_hidden_farther_agree  # looks, looks_hidden, ..._farther, ..._agree, ..._farther_agree_ahead, map, none
    max_uncertainty_m: 0.04      # a sigma above this is published invalid (the controller retakes)
    threads: 1                   # torch threads per network
    mirror_average: true         # average the picture's and its mirror's prediction
    decline: true                # weights with a decline limit publish what they cannot read invalid
    snapshot_timeout_s: 1.0      # wall time a picture waits for its joint state (and near depth)
    image_durability: transient_local  # volatile for a camera driver that keeps no history
    near_camera: fuse            # off, fill (only where the torso camera cannot answer), fuse
