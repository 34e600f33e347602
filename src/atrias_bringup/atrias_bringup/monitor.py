"""The walk's monitor node: collects the per-step record of one walk from the graph's topics."""

from __future__ import annotations

import json
import math
import time

from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import String

from atrias_interfaces import graph
from atrias_msgs.msg import GroundTruthStep, ImpactEvent, NodeReady, StepLengthEstimate


class Monitor(Node):
    """Collects the walk's per-step record from the graph's topics (and records them, if asked)."""

    def __init__(self, image_latency: bool = True):
        """image_latency: read the pictures to time image -> estimate (a perception walk's figure;
        a reader of the pictures makes the simulator render them)."""
        super().__init__(graph.MONITOR)
        self.impacts: dict[int, ImpactEvent] = {}
        self.truths: dict[int, GroundTruthStep] = {}
        self.estimates: dict[int, StepLengthEstimate] = {}
        self.status = None
        self.report = {}
        self.message_count = 0  # every message this node took: the end-of-walk drain waits for quiet
        self._subscribe(ImpactEvent, graph.IMPACT, lambda m: self.impacts.__setitem__(m.step_index, m), graph.EVENTS)
        self._subscribe(GroundTruthStep, graph.GROUND_TRUTH, lambda m: self.truths.__setitem__(m.step_index, m),
                        graph.EVENTS)
        self._subscribe(StepLengthEstimate, graph.ESTIMATE, self._on_estimate, graph.ESTIMATES)
        self._subscribe(String, graph.SIM_STATUS, self._on_status, graph.LATEST)
        # Wall-clock receipt of each image and of its estimate: the graph's image -> estimate latency.
        # Best effort: the monitor is a viewer, never a reader the walk waits on for its pictures.
        self.image_seen: dict[tuple[int, int], float] = {}
        self.estimate_seen: dict[tuple[int, int], float] = {}
        if image_latency:
            self._subscribe(Image, graph.IMAGE, self._on_image, qos_profile_sensor_data)
        self._subscribe(String, graph.CONTROLLER_REPORT, self._on_report, graph.LATEST)

    def _subscribe(self, message_type, topic, callback, qos):
        def counted(msg):
            self.message_count += 1
            callback(msg)

        self.create_subscription(message_type, topic, counted, qos)

    def announce(self, subscribed_topics):
        """Say ready (the simulator waits for it by name): every subscription, the recorder's too, exists."""
        self.create_publisher(NodeReady, graph.READY, graph.LATEST).publish(
            NodeReady(node_name=self.get_fully_qualified_name(), role="monitor", subscribed_topics=subscribed_topics))

    def estimate_readers_unmatched(self) -> int:
        """This node's readers of the estimates (the recorder's too) that no estimator has matched yet.
        The start-up check covers only the simulator's topics; an estimate reader matched late still
        gets every estimate (transient local), but only once it is matched."""
        return sum(1 for s in self.subscriptions if s.topic_name == graph.ESTIMATE and s.get_publisher_count() == 0)

    def _on_image(self, msg):
        self.image_seen[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = time.monotonic()

    def _on_estimate(self, msg):
        # The step's record is the estimate it walked on: the controller takes the first valid one
        # (a retake's answer replaces an invalid one); a later valid one is said, not recorded.
        kept = self.estimates.get(msg.step_index)
        if kept is None or not kept.valid:
            self.estimates[msg.step_index] = msg
        elif msg.valid:
            self.get_logger().warning(f"step {msg.step_index}: a second valid estimate ({msg.step_length_m:.4f} m, "
                                      f"{msg.source or 'picture'}) after the one walked on ({kept.step_length_m:.4f} m)")
        self.estimate_seen[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = time.monotonic()

    def latencies(self):
        return [self.estimate_seen[k] - self.image_seen[k] for k in self.estimate_seen if k in self.image_seen]

    def _latency(self, estimate) -> float:
        """Wall time from the picture's arrival here to its estimate's (NaN if either is missing)."""
        if estimate is None:
            return math.nan
        key = (estimate.header.stamp.sec, estimate.header.stamp.nanosec)
        if key not in self.image_seen or key not in self.estimate_seen:
            return math.nan
        return self.estimate_seen[key] - self.image_seen[key]

    def _on_status(self, msg):
        self.status = json.loads(msg.data)

    def _on_report(self, msg):
        self.report = json.loads(msg.data)

    def rows(self):
        """One row a step that ended in an impact, and, after a fall before its impact, one row of
        the step that fell (its estimate is often what felled it; `fell_mid_step`, as eval-mc)."""
        rows = []
        steps = sorted(self.impacts)
        fell_mid_step = None
        if (self.status or {}).get("state") == "fell" and (not steps or self.impacts[steps[-1]].on_stone):
            fell_mid_step = steps[-1] + 1 if steps else 0
            if fell_mid_step in self.truths or fell_mid_step in self.estimates:
                steps.append(fell_mid_step)
        for step in steps:
            impact = self.impacts.get(step)
            truth = self.truths.get(step)  # ground truth of the step that ended here
            estimate = self.estimates.get(step)
            true_length = truth.step_length_m if truth else math.nan
            predicted = estimate.step_length_m if estimate and estimate.valid else math.nan
            rows.append({
                "step": step,
                "true_step_length_m": true_length,
                "predicted_step_length_m": predicted,
                "prediction_error_m": predicted - true_length,
                "predicted_sigma_m": estimate.uncertainty_m if estimate and estimate.valid else math.nan,
                "estimate_valid": bool(estimate.valid) if estimate else False,
                "estimate_source": estimate.source if estimate else "",
                "in_view_probability": estimate.in_view_probability if estimate else math.nan,
                "inference_latency_s": estimate.inference_latency_s if estimate else math.nan,
                "image_to_estimate_latency_s": self._latency(estimate),
                "actual_step_length_m": impact.step_length_actual_m if impact else math.nan,
                "foot_placement_error_m": impact.foot_placement_error_m if impact else math.nan,
                "on_stone": bool(impact.on_stone) if impact else False,
                "fell_mid_step": impact is None,
            })
        return rows
