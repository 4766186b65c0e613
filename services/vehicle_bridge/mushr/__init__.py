"""The MuSHR car over its ROS interface: names and Zenoh keys, messages, state estimate, drive command.

MuSHR (ROS Noetic) takes `ackermann_msgs/AckermannDriveStamped` drives and gives `geometry_msgs/PoseStamped` poses
and `nav_msgs/Odometry`; the bridges on the car (zenoh-bridge-ros1, zenoh-bridge-ros2dds) carry them over Zenoh.
One module each:

- `topics`: the car's ROS names and topics, and the Zenoh keys the bridges map them to;
- `codec`: the messages (de)serialised with rosbags (ROS 1 or CDR), decoded into the typed values below;
- `estimation`: the ego's state from its pose and odometry, the other cars as perceived vehicles;
- `governor`: the tracker's Commands as drives for the speed-controlled VESC;
- `car`: the bridge's view of the car (`MushrCar`), per input and per timer tick.

All but `codec` are pure (times injected, no rosbags, Zenoh or files); `codec` is bytes in, typed values out.
"""

from services.vehicle_bridge.mushr.car import Frame, MushrCar
from services.vehicle_bridge.mushr.codec import (
    ACKERMANN_DRIVE_MSG,
    ACKERMANN_DRIVE_STAMPED_MSG,
    RosCodec,
    RosDecodeError,
    ackermann_types,
    yaw_of,
)
from services.vehicle_bridge.mushr.estimation import EgoEstimator, OdomSample, OtherCars, PoseSample
from services.vehicle_bridge.mushr.governor import Drive, DriveGovernor, DriveReason, Setpoint
from services.vehicle_bridge.mushr.topics import (
    DRIVE,
    DRIVE_STAMPED,
    ODOMETRY,
    POSE_STAMPED,
    CarTopics,
    PoseSource,
    RosVersion,
    ros1_datatype,
    ros1_key,
    ros2_key,
    ros_name,
)

__all__ = [
    "ACKERMANN_DRIVE_MSG", "ACKERMANN_DRIVE_STAMPED_MSG", "DRIVE", "DRIVE_STAMPED", "ODOMETRY", "POSE_STAMPED",
    "CarTopics", "Drive", "DriveGovernor", "DriveReason", "EgoEstimator", "Frame", "MushrCar", "OdomSample",
    "OtherCars", "PoseSample", "PoseSource", "RosCodec", "RosDecodeError", "RosVersion", "Setpoint", "ackermann_types",
    "ros1_datatype", "ros1_key", "ros2_key", "ros_name", "yaw_of",
]
