# Motor torque command for the four ATRIAS leg motors, one per control tick, or a policy held
# for several ticks.
# Motor-side torque: the joint torque is the gear ratio (50) times this value.

std_msgs/Header header       # stamp: sim time of the state this command answers
uint64 tick                  # simulator tick this command answers (lockstep)
uint32 step_index            # the step it was computed for: lockstep refuses a command for another step
string[] joint_names         # e.g. left_motor_a, left_motor_b, right_motor_a, right_motor_b
float64[] motor_torque       # [N m], same order as joint_names (saturated)

# A held policy (atrias_control.policy), when hold_ticks > 1: on ticks tick .. tick + hold_ticks - 1
# of the same step a lockstep simulator applies (free-running: the last motor_torque holds until the next command)
#   clip(feedforward_torque + feedback_gain (x - reference_state), -torque_limit, torque_limit)
# with x the pinned state (q5 = [torso pitch, stance leg a, b, swing leg a, b] and its rates, in the
# stance of step_index), and asks for a new command only after. hold_ticks 0 or 1: this tick only.
uint32 hold_ticks
float64[] feedforward_torque # [N m] unsaturated, joint_names order
float64[] reference_state    # (q5 [rad], dq5 [rad/s]) the law was evaluated at
float64[] feedback_gain      # 4 x 10, row-major, rows in joint_names order [N m / rad, N m s / rad]
float64 torque_limit         # [N m]
