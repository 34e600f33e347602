"""The README's main command: walk ATRIAS on random stepping stones with vision in the loop.

The node graph it starts (separate processes by default):

  atrias_sim/simulator_node          --/joint_states, /clock, /camera/image_raw, /impact-->
  atrias_perception/step_length_estimator  --/step_length_estimate-->
  atrias_control/controller_node     --/joint_torque_command--> simulator
"""

from __future__ import annotations

import sys

GRAPH = __doc__


def main(argv: list[str] | None = None) -> int:
    print(GRAPH)
    print("not built yet: the simulator, estimator and controller nodes are still being written "
          "(issues 4-6); `make eval-control` walks the rigid reference model already.", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
