"""
Motion-sickness-aware speed planning along a given road, for ROS 2 Jazzy.

The pure core (road geometry, the UniPG motion-sickness model, ISO 2631-1,
the spatial NMPC and whole-route planning) never imports rclpy; only
:mod:`ms_speed_planner.node` does.
"""

__version__ = "0.1.0"
