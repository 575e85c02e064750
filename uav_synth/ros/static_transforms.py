"""The latched ``/tf_static`` of the generator's camera frames (:class:`StaticTransforms`):
tf2_ros' broadcaster when it is installed, else a transient-local ``tf2_msgs/TFMessage``
publisher, else nothing (the PyPI wheels have neither; the camera pose topic remains).
"""

from __future__ import annotations

from typing import Any

from geometry_msgs.msg import TransformStamped
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile

TF_STATIC_TOPIC = '/tf_static'


class StaticTransforms:
    """Latched ``/tf_static`` of every camera frame, when tf2 messages are installed.

    Every message carries all transforms sent so far (a late subscriber gets the last one
    only), as tf2_ros' StaticTransformBroadcaster does; it is used when importable.
    """

    def __init__(self, node: Node, latched: QoSProfile) -> None:
        self._transforms: dict[str, TransformStamped] = {}
        self._broadcaster: Any = None  # tf2_ros.StaticTransformBroadcaster, if importable
        self._publisher: Publisher | None = None
        self._message: Any = None  # tf2_msgs.msg.TFMessage, if importable
        try:
            from tf2_ros import StaticTransformBroadcaster
        except ImportError:
            try:
                from tf2_msgs.msg import TFMessage
            except ImportError:
                return
            self._message = TFMessage
            self._publisher = node.create_publisher(TFMessage, TF_STATIC_TOPIC, latched)
            return
        self._broadcaster = StaticTransformBroadcaster(node)

    @property
    def available(self) -> bool:
        """False when neither tf2_ros nor tf2_msgs can be imported."""
        return self._broadcaster is not None or self._publisher is not None

    def send(self, transform: TransformStamped) -> None:
        """Add or replace the transform of its child frame and publish them all."""
        if self._broadcaster is not None:
            self._broadcaster.sendTransform(transform)
        elif self._publisher is not None:
            self._transforms[transform.child_frame_id] = transform
            self._publisher.publish(self._message(transforms=list(self._transforms.values())))
