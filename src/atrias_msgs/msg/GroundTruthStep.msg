# Ground truth for the step about to start. The estimator must not subscribe to this topic;
# the controller reads it only in `truth` mode (the paper's "without perception" baseline).

std_msgs/Header header       # stamp: sim time of the impact; frame_id: odom
uint32 step_index            # index of the step about to start
float64 step_length_m        # stance toe -> next stone centre along +x
float64 camera_to_stone_m    # the CNN's label: camera -> next stone centre along +x
float64 camera_offset_m      # camera minus stance toe along +x
int32 next_stone_index
