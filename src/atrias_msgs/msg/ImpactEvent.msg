# Published by the simulator when the swing toe touches down and a step ends.

uint8 LEFT=0
uint8 RIGHT=1

std_msgs/Header header           # stamp: sim time of the impact; frame_id: odom
uint32 step_index                # index of the step that just ended (0 = first step)
uint8 stance_leg                 # the leg that is stance from now on (LEFT or RIGHT)
int32 stone_index                # stone the toe landed on, -1 if it missed every stone
bool on_stone                    # toe contact point lies on the stone's top face
float64 foot_placement_error_m   # toe contact point minus stone centre along +x
float64 step_length_actual_m     # new stance toe minus old stance toe along +x
geometry_msgs/Point toe_position   # toe contact point in odom
geometry_msgs/Point camera_position  # camera optical centre in odom at the impact
