"""The optional ROS 2 bridge over rmw_zenoh (``[ros2]``, docs/ros2.md).

:mod:`.rmw_zenoh` holds rmw_zenoh's wire rules (key expressions, liveliness tokens, QoS strings,
attachments, GIDs), :mod:`.messages` the ROS 2 messages as ``rosbags`` serializes them, and
:mod:`.bridge` the service component. The first two need the ``ros2`` extra (``rosbags``,
``xxhash``); the component imports them only when it is enabled.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "bridge": ["Ros2Bridge"],
        "messages": ["MessageError", "joint_state_cdr", "pose_stamped_cdr", "type_hash"],
        "rmw_zenoh": [
            "Attachment",
            "EntityKind",
            "Node",
            "ProtocolError",
            "Qos",
            "entity_gid",
            "topic_keyexpr",
        ],
    },
)
