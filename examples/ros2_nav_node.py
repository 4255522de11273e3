"""Example ROS 2 node: drive a robot to a goal with an exported jaxnav actor (`actor.npz`).

A thin shell around `jaxnav.deploy.Controller`: it keeps the latest LaserScan, Odometry and goal
and, on a timer at the controller's trained period (`controller.period_s`), publishes
`controller.command(...)` as a Twist. All the navigation logic (resampling the scan to the
trained beam layout, the goal in the robot frame, the arrival stop, the scanner warnings) is the
controller's. Until a scan, an odometry message and a goal have arrived it publishes zero.

Needs ROS 2 (rclpy, sensor_msgs, nav_msgs, geometry_msgs) and NumPy; no JAX. Copy
`jaxnav/__init__.py`, `jaxnav/config.py`, `jaxnav/policy_numpy.py`, `jaxnav/policies/` and
`jaxnav/deploy.py` (or install jaxnav) onto the robot, then:

    python3 examples/ros2_nav_node.py --ros-args -p actor:=/path/actor.npz \
        -p goal_x:=3.0 -p goal_y:=1.5          # or publish a PoseStamped on /goal_pose

Parameters: `actor` (a path, or `default` for the policy shipped with jaxnav), `goal_x`,
`goal_y` (metres, odometry frame; NaN = wait for a goal message), `scan_topic` (/scan),
`odom_topic` (/odom), `goal_topic` (/goal_pose, a geometry_msgs/PoseStamped in the odometry
frame), `cmd_topic` (/cmd_vel), `robot_radius` (metres; 0 = the radius the actor was
evaluated with; used by actors trained with `--env.obs-clearance`), `plan_topic` (empty = off;
e.g. /plan: a nav_msgs/Path from a global planner, such as nav2's, in the odometry frame: the
policy then heads for the point `lookahead` metres along it, 1.0 by default, and the path's end
is the goal; `jaxnav.deploy.waypoint_on_path`). The laser must sit at the robot's centre facing
forward (or its scan be transformed so first).
"""

from __future__ import annotations

import math
import warnings

import rclpy
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import LaserScan

from jaxnav.deploy import (
    Controller,
    pose_from_odometry,
    velocity_from_odometry,
    waypoint_on_path,
)


class NavNode(Node):
    """Subscribes to scan, odometry and goal; publishes the controller's Twist every period."""

    def __init__(self) -> None:
        """Declare the parameters, load the actor, wire the topics and the timer."""
        super().__init__("jaxnav_nav")
        actor = self.declare_parameter("actor", "actor.npz").value
        goal_x = self.declare_parameter("goal_x", math.nan).value
        goal_y = self.declare_parameter("goal_y", math.nan).value
        scan_topic = self.declare_parameter("scan_topic", "/scan").value
        odom_topic = self.declare_parameter("odom_topic", "/odom").value
        goal_topic = self.declare_parameter("goal_topic", "/goal_pose").value
        cmd_topic = self.declare_parameter("cmd_topic", "/cmd_vel").value
        robot_radius = self.declare_parameter("robot_radius", 0.0).value

        self.controller = Controller.load(actor, robot_radius_m=robot_radius or None)
        self.goal = None if math.isnan(goal_x) or math.isnan(goal_y) else (goal_x, goal_y)
        self.scan = None
        self.odom = None
        self.create_subscription(LaserScan, scan_topic, self.on_scan, qos_profile_sensor_data)
        self.create_subscription(Odometry, odom_topic, self.on_odom, 10)
        self.create_subscription(PoseStamped, goal_topic, self.on_goal, 10)
        plan_topic = self.declare_parameter("plan_topic", "").value
        self.lookahead = float(self.declare_parameter("lookahead", 1.0).value)
        self.plan = None  # [(x, y), ...] metres, odometry frame, or None: head for the goal
        if plan_topic:
            self.create_subscription(Path, plan_topic, self.on_plan, 10)
        self.cmd = self.create_publisher(Twist, cmd_topic, 10)
        self.create_timer(self.controller.period_s, self.on_timer)
        self.get_logger().info(
            f"actor {actor}: command every {self.controller.period_s} s "
            f"({'from the actor' if self.controller.period_from_metadata else 'default'}), "
            f"v <= {self.controller.v_max} m/s, |omega| <= {self.controller.w_max} rad/s, "
            f"stop within {self.controller.goal_radius_m} m of the goal"
        )

    def on_scan(self, msg: LaserScan) -> None:
        """Keep the latest scan."""
        self.scan = msg

    def on_odom(self, msg: Odometry) -> None:
        """Keep the latest odometry."""
        self.odom = msg

    def on_goal(self, msg: PoseStamped) -> None:
        """Take a new goal (x, y in metres, odometry frame)."""
        self.goal = (msg.pose.position.x, msg.pose.position.y)
        self.plan = None  # a plan for the old goal no longer leads here
        self.get_logger().info(f"goal ({self.goal[0]:.2f}, {self.goal[1]:.2f}) m")

    def on_plan(self, msg: Path) -> None:
        """Take a planned path (odometry frame): waypoints come from it, its end is the goal."""
        points = [(p.pose.position.x, p.pose.position.y) for p in msg.poses]
        if points:
            self.plan, self.goal = points, points[-1]

    def on_timer(self) -> None:
        """Publish the controller's command for the latest inputs (zero until all arrived)."""
        twist = Twist()
        if self.scan is not None and self.odom is not None and self.goal is not None:
            pose = pose_from_odometry(self.odom)
            waypoint = None
            if self.plan is not None:
                waypoint = waypoint_on_path(self.plan, pose[:2], self.lookahead)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                v, w = self.controller.command(
                    self.scan,
                    pose,
                    velocity_from_odometry(self.odom),
                    self.goal,
                    waypoint=waypoint,
                )
            for warning in caught:  # the controller warns once per scanner problem
                self.get_logger().warning(str(warning.message))
            twist.linear.x, twist.angular.z = v, w
        self.cmd.publish(twist)


def main() -> None:
    """Run the node until interrupted, then stop the robot."""
    rclpy.init()
    node = NavNode()
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.cmd.publish(Twist())
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
