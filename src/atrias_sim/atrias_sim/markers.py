"""The walk's scene for RViz and Foxglove as visualization_msgs markers (no rclpy), all in odom:
the stones of the simulator's stone window (boxes), the true next-step point (red) and the
estimator's predicted one (blue, with a one-sigma error bar along the walk) and a label.

Only the step length along +x is estimated; both points are drawn where that foot would land if
it walked exactly that step: in the swing foot's plane (the planar robot's feet keep their
lateral offset) on the next stone's top face, so the red and blue points differ in x only.

Marker ids are fixed per namespace (a stone slot's id is the slot's), so each message replaces
what the last one drew instead of piling up; a step's impact deletes the last step's prediction.
"""

from __future__ import annotations

import dataclasses
import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from atrias_description.urdf_kinematics import ODOM_FRAME
from atrias_sim.simulator import AtriasSimulator, other
from atrias_sim.terrain import Stone

NS_STONES = "stones"
NS_TRUTH = "next_step_truth"
NS_PREDICTION = "next_step_prediction"
NS_SIGMA = "next_step_sigma"
NS_LABEL = "next_step_label"
STONE_COLOUR = ColorRGBA(r=0.55, g=0.55, b=0.55, a=0.9)
NEXT_STONE_COLOUR = ColorRGBA(r=0.75, g=0.7, b=0.55, a=0.9)
TRUTH_COLOUR = ColorRGBA(r=0.9, g=0.1, b=0.1, a=1.0)
PREDICTION_COLOUR = ColorRGBA(r=0.1, g=0.3, b=1.0, a=1.0)
LABEL_COLOUR = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
POINT_DIAMETER_M = 0.03
LABEL_HEIGHT_M = 0.3  # the label floats this far above the stone top
TICK_HALF_HEIGHT_M = 0.02  # the error bar's end ticks


@dataclasses.dataclass(frozen=True)
class NextStep:
    """Where the step about to start should land, as known at its picture (the impact)."""
    step_index: int
    next_stone_index: int
    stance_toe_x: float  # the step length is measured from here, along odom's x
    foot_y: float  # the swing foot's plane
    top_z: float  # the next stone's top face
    true_step_length_m: float

    def point(self, step_length_m: float) -> Point:
        return Point(x=self.stance_toe_x + float(step_length_m), y=self.foot_y, z=self.top_z)


def next_step(sim: AtriasSimulator) -> NextStep | None:
    """The step the simulator is about to walk (None past the last stone); its true length is
    the one take_view reports (stance toe -> next stone centre along +x)."""
    stone = sim.next_stone
    if stone is None:
        return None
    toe = sim.toe(sim.stance)
    return NextStep(step_index=sim.step_index, next_stone_index=sim.target_stone, stance_toe_x=float(toe[0]),
                    foot_y=float(sim.toe(other(sim.stance))[1]), top_z=stone.height,
                    true_step_length_m=float(stone.x - toe[0]))


def _marker(ns: str, marker_id: int, kind: int, stamp: Time) -> Marker:
    marker = Marker(ns=ns, id=marker_id, type=kind, action=Marker.ADD)
    marker.header.stamp = stamp
    marker.header.frame_id = ODOM_FRAME
    marker.pose.orientation.w = 1.0
    return marker


def _delete(ns: str, marker_id: int, stamp: Time) -> Marker:
    marker = _marker(ns, marker_id, Marker.CUBE, stamp)
    marker.action = Marker.DELETE
    return marker


def _point_marker(ns: str, point: Point, colour: ColorRGBA, stamp: Time) -> Marker:
    marker = _marker(ns, 0, Marker.SPHERE, stamp)
    marker.pose.position = point
    marker.scale.x = marker.scale.y = marker.scale.z = POINT_DIAMETER_M
    marker.color = colour
    return marker


def stone_markers(slots: list[tuple[int, Stone | None]], stamp: Time, next_stone: Stone | None = None) -> list[Marker]:
    """One box per stone-window slot (id = slot); a parked slot (None) deletes its box."""
    markers = []
    for slot, stone in slots:
        if stone is None:
            markers.append(_delete(NS_STONES, slot, stamp))
            continue
        marker = _marker(NS_STONES, slot, Marker.CUBE, stamp)
        marker.pose.position = Point(x=stone.x, y=stone.y, z=stone.height / 2)
        marker.scale.x, marker.scale.y, marker.scale.z = stone.length, stone.width, stone.height
        marker.color = NEXT_STONE_COLOUR if stone == next_stone else STONE_COLOUR
        markers.append(marker)
    return markers


def _label(step: NextStep, text: str, stamp: Time) -> Marker:
    marker = _marker(NS_LABEL, 0, Marker.TEXT_VIEW_FACING, stamp)
    marker.pose.position = Point(x=step.stance_toe_x + step.true_step_length_m, y=step.foot_y,
                                 z=step.top_z + LABEL_HEIGHT_M)
    marker.scale.z = 0.06  # text height
    marker.color = LABEL_COLOUR
    marker.text = text
    return marker


def impact_markers(slots: list[tuple[int, Stone | None]], step: NextStep, stamp: Time,
                   next_stone: Stone | None = None) -> MarkerArray:
    """At an impact: the stones, the true point of the step about to start, and the last step's
    prediction deleted (its estimate comes later, `prediction_markers`)."""
    markers = stone_markers(slots, stamp, next_stone)
    markers.append(_point_marker(NS_TRUTH, step.point(step.true_step_length_m), TRUTH_COLOUR, stamp))
    markers += [_delete(NS_PREDICTION, 0, stamp), _delete(NS_SIGMA, 0, stamp)]
    markers.append(_label(step, f"step {step.step_index}: true {step.true_step_length_m:.3f} m", stamp))
    return MarkerArray(markers=markers)


def prediction_markers(step: NextStep, valid: bool, step_length_m: float, sigma_m: float, stamp: Time,
                       status: str = "") -> MarkerArray:
    """The estimate of `step`: its point (blue) and one sigma each side along the walk; an invalid
    estimate deletes them and says why on the label."""
    if not valid or not math.isfinite(step_length_m):
        return MarkerArray(markers=[_delete(NS_PREDICTION, 0, stamp), _delete(NS_SIGMA, 0, stamp),
                                    _label(step, f"step {step.step_index}: true {step.true_step_length_m:.3f} m, "
                                                 f"no valid estimate ({status})", stamp)])
    point = step.point(step_length_m)
    markers = [_point_marker(NS_PREDICTION, point, PREDICTION_COLOUR, stamp)]
    if math.isfinite(sigma_m) and sigma_m > 0:
        bar = _marker(NS_SIGMA, 0, Marker.LINE_LIST, stamp)
        bar.scale.x = 0.006  # line width
        bar.color = PREDICTION_COLOUR
        low, high = point.x - sigma_m, point.x + sigma_m
        bar.points = [Point(x=low, y=point.y, z=point.z), Point(x=high, y=point.y, z=point.z)]
        for x in (low, high):
            bar.points += [Point(x=x, y=point.y, z=point.z - TICK_HALF_HEIGHT_M),
                           Point(x=x, y=point.y, z=point.z + TICK_HALF_HEIGHT_M)]
        markers.append(bar)
        sigma_text = f" \u00b1 {sigma_m:.3f}"
    else:
        markers.append(_delete(NS_SIGMA, 0, stamp))
        sigma_text = ""
    markers.append(_label(step, f"step {step.step_index}: true {step.true_step_length_m:.3f} m, "
                                f"predicted {step_length_m:.3f}{sigma_text} m", stamp))
    return MarkerArray(markers=markers)
