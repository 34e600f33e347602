# What the controller asks of the simulator when it cannot start a step safely.
# It never steps on a guess: without a usable step length it asks for the picture again, and
# after `max_retakes` it ends the walk before the step, saying why.

uint8 RETAKE=0               # publish the step's picture again (image, camera info, joint state, near depth and its camera info, ground truth)
uint8 HALT=1                 # end the walk now, before this step: no usable step length

std_msgs/Header header       # stamp: the step's (its impact's; 0 for step 0)
uint32 step_index            # the step about to start
uint8 request                # RETAKE or HALT
string reason
