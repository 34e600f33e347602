# Published by the simulator when the swing toe touches down and a step ends.

uint8 LEFT=0
uint8 RIGHT=1

std_msgs/Header header           # stamp: sim time of the impact; frame_id: odom
uint32 step_index                # index of the step that just ended (0 = first step)
uint8 stance_leg                 # the leg that is stance from now on (LEFT or RIGHT)
int32 stone_index                # stone the toe landed on, -1 if it missed every stone
bool on_stone                    # the toe lies over the stone's top face and touches it
float64 foot_placement_error_m   # toe minus the target stone's centre along +x (the target even where stone_index names another)
float64 step_length_actual_m     # new stance toe minus old stance toe along +x
geometry_msgs/Point toe_position   # the toe frame's origin in odom (the foot sphere's centre, its radius above the contact)
geometry_msgs/Point camera_position  # camera optical centre in odom at the impact
