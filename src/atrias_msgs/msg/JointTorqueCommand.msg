# Motor torque command for the four ATRIAS leg motors, one per control tick.
# Motor-side torque: the joint torque is the gear ratio (50) times this value.

std_msgs/Header header       # stamp: sim time of the state this command answers
uint64 tick                  # simulator tick this command answers (lockstep)
uint32 step_index            # the step it was computed for: lockstep refuses a command for another step
string[] joint_names         # e.g. left_motor_a, left_motor_b, right_motor_a, right_motor_b
float64[] motor_torque       # [N m], same order as joint_names
