# A node of the walk graph says it is ready: its weights and gait library are loaded and every
# subscription it needs exists. The simulator starts the walk only once each node it was told
# to wait for has said so (by node name, not by counting subscribers).

std_msgs/Header header       # unused (readiness is latched, not timed)
string node_name             # fully qualified, e.g. /atrias_step_length_estimator
string role                  # "estimator", "controller" or "monitor" (the walk's own reader)
string[] subscribed_topics   # the simulator checks that its publishers see these readers
# A controller's settings that must be the simulator's (it refuses to start otherwise); 0 / "": none
float64 control_period_s     # [s]
string initial_stance_leg    # "left" or "right"
