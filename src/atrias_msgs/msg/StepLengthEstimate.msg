# Estimate of the upcoming step length, made from one torso-camera image taken at foot impact.
# All distances are along the walking direction (+x of the odom frame, REP 103/105) in metres.

std_msgs/Header header       # stamp: the image's (sim time of the impact); frame_id: odom, the frame the distances lie along
uint32 step_index            # index of the step this estimate is for (the step about to start)
float64 step_length_m        # stance toe -> next stone centre = camera_to_stone_m + camera_offset_m
float64 camera_to_stone_m    # camera -> next stone centre behind step_length_m (the CNN's own where source is "picture")
float64 camera_offset_m      # camera minus stance toe, from joint encoders (forward kinematics)
float64 uncertainty_m        # one-sigma uncertainty of step_length_m (a network without a sigma: its validation residual spread)
bool valid                   # false: the numbers above must not be used
float64 inference_latency_s  # wall time of the networks' inference (0 where none ran; the waits for the
                             # picture's joint state and depth are not in it)
string status                # starts with "ok" when valid (then what was fused or left out), else why not
# What the estimator sees (NaN without its seeing heads):
float64 in_view_probability      # that the next stone is wholly in the picture; <= 0.5: the picture's own look is not used
float64 next_but_one_camera_to_stone_m  # camera -> the stone after the next (the next picture fuses it)
float64 next_but_one_uncertainty_m      # NaN (or 0, the default of an estimator without a second look): no look
string source                    # for people: "" (no estimate ran), "picture", "fused with the previous picture",
                                 # "previous picture", "stone map (N looks)", "near camera", "..., fused with the near camera"
# step_length_m rests on this picture's own look at the next stone (alone or fused with another);
# false where the previous picture's look, a stone map or the near camera (its veto or its fill)
# replaced it, where the picture gave no estimate (invalid, next stone out of view), and by
# default: the picture read another stone, so its next-but-one look is not of the stone after the target
bool picture_saw_next_stone
